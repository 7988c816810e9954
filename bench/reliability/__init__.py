"""Reliability suites (``make reliability``): fuzzed ingest, and the other suites of issue 9."""
