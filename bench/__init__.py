"""Benchmarks; each script runs on its own (python bench/bench_X.py [--quick] [--json])."""
