"""Benchmarks: ``python -m bench.run_all`` (from the repository root) writes BENCHMARKS.md."""
