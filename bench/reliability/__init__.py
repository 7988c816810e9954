"""Reliability suites (issue 9, ``make reliability``): each writes ``bench/reliability/out/<suite>.json``;
``report.py`` renders RELIABILITY.md from all of them."""
