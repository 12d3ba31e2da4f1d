"""Experiments: the evaluation runner that rolls policies (and safety layers) out on scenarios."""
