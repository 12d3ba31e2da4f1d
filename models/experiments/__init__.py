"""Experiments, the top of the application: the ``cbfqp`` command line
(:mod:`models.experiments.cli`), the method registry (:mod:`models.experiments.methods`:
policy + optional safety layer, by name), the evaluation runner
(:mod:`models.experiments.evaluation`) that rolls methods out on scenarios, Table I
(:mod:`models.experiments.table1`), the figures, the benchmarks
(:mod:`models.experiments.bench`, ``cbfqp bench ...``) and the practitioner layers' variants and
report."""
