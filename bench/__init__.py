"""Benchmarks and the known answers they share with the tests (not part of the `uavfl` package).

Run from the repository root: `python -m bench.NAME [ARGS] [--out docs/bench/NAME.txt]`; each
prints (and with --out writes) a header of command, commit and load first (bench/report.py).
docs/bench/README.md lists which command made each file there.
"""
