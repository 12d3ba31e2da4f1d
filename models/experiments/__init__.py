"""Experiments: the method registry (:mod:`models.experiments.methods`: policy + optional safety
layer, by name) and the evaluation runner (:mod:`models.experiments.evaluation`) that rolls
methods out on scenarios."""
