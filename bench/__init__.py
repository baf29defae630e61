"""Benchmarks and the known answers they share with the tests (not part of the `uavfl` package).

Run from the repository root: `python -m bench.planner`, `python -m bench.accuracy MODEL`,
`python -m bench.fl_round`.
"""
