"""RELIABILITY.md is rendered from the suites' JSON output (bench/reliability/report.py)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from bench.reliability.report import load_suites, main, render, tally


def _doc(suite: str, cases: dict, failures: list, **kw: object) -> dict:
    return {"suite": suite, "machine": "test box, 2 cores", "cases": cases, "failures": failures,
            "peak_rss_mb": 123.4, "memory_limit_mb": kw.get("limit"), "wall_s": 9.5, "notes": ["a note"]}


def test_report_counts_every_suite(tmp_path: Path) -> None:
    crash = _doc("crash", {"runner": {"n": 12, "outcomes": {"rerun completed, identical bytes": 10,
                                                            "rerun failed": 1,
                                                            "finished before the kill (not counted as a kill)": 1}}},
                 [{"kind": "runner", "outcome": "rerun failed", "stderr": "boom"}])
    bad = _doc("bad_config", {"node.params": {"n": 5, "outcomes": {"exit 2, one line": 5}},
                              "file": {"n": 2, "outcomes": {"exit 2, one line": 1, "exit 1": 1}}},
               [{"kind": "file", "outcome": "exit 1", "case": "x | y"}], limit=4096)
    for d in (crash, bad):
        (tmp_path / f"{d['suite']}.json").write_text(json.dumps(d))
    docs = load_suites(tmp_path)
    assert [d["suite"] for d in docs] == ["bad_config", "crash"]
    assert tally(docs[1]) == {"cases": 11, "passed": 10, "failed": 1}
    text = render(docs)
    assert "**18 cases** in 2 suites: 16 passed, 2 failed." in text
    assert "| bad_config | 7 | 6 | 1 | 123 MB | 4096 MiB | 10 s |" in text
    assert "Kills survived (crash): 10 of 11." in text
    assert "| file | 2 | exit 2, one line: 1; exit 1: 1 |" in text and "x \\| y" in text
    out = tmp_path / "R.md"
    main(["--from", str(tmp_path), "--out", str(out)])
    assert out.read_text() == text


def test_a_malformed_suite_document_is_named(tmp_path: Path) -> None:
    (tmp_path / "x.json").write_text(json.dumps({"suite": "x", "cases": {}}))
    with pytest.raises(SystemExit, match=r"x.json: field 'machine' missing"):
        load_suites(tmp_path)


def test_cases_with_several_checks_and_kills_that_did_nothing(tmp_path: Path) -> None:
    """A fuzz case records one outcome per check (strict, recover, ...): the case counts once. A crash draw
    that fell after the run ended is no kill and does not count."""
    fuzz = _doc("fuzz_ingest", {"bitflip": {"n": 3, "outcomes": {"strict:ok": 3, "recover:exact": 2,
                                                                  "recover:lost": 1}}},
                [{"kind": "bitflip", "detail": "recover lost a message"}])
    crash = _doc("crash", {"runner": {"n": 4, "outcomes": {"rerun completed, identical bytes": 4}},
                           "no kill (the moment drawn fell after the run)": {"n": 9, "outcomes": {"runner": 9}}}, [])
    assert tally(fuzz) == {"cases": 3, "passed": 2, "failed": 1}
    assert tally(crash) == {"cases": 4, "passed": 4, "failed": 0}
    assert "Kills survived (crash): 4 of 4." in render([{**crash, "_file": "crash.json"}])
