"""Benchmarks that are library code: the synthetic recall task (:mod:`~recast_rl.benchmarks.recall`), the
project's main memory benchmark (docs/objectives.md). ``benchmarks/recall.py`` is its command line."""
