"""Evaluation and benchmarks: the timed perception + policy tick, scenario benchmarks, baselines."""
