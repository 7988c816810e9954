"""Reliability suites (issue 9): each writes ``bench/reliability/out/<suite>.json``."""
