"""The MCAP conformance suite (416 files) read through statemerge's reader layer.

Streamed read: every record in file order, into chunks, MessageIndex left out, must equal the
``records`` of the expected .json.  Indexed read (summary + chunk index, as upstream's Python
indexed runner): only where upstream applies it -- variants with ch, chx, mx, rch, rsh and at
least one Message; the expected value is built from ``records`` as upstream's runner does.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from statemerge.datasets.mcap_io import read_indexed, read_streamed

DATA = Path(__file__).resolve().parents[1].parent / "shared" / "mcap-conformance" / "data"
FILES = sorted(DATA.glob("*/*.mcap"))
INDEXED_FEATURES = {"ch", "chx", "mx", "rch", "rsh"}


def _norm(obj: object) -> str:
    return json.dumps(obj, sort_keys=True)


def _expected(mcap: Path) -> dict:
    return json.loads(mcap.with_suffix(".json").read_text())


def _indexed_applies(doc: dict) -> bool:
    feats = set(doc["meta"]["variant"]["features"])
    return INDEXED_FEATURES <= feats and any(r["type"] == "Message" for r in doc["records"])


def _expected_indexed(records: list[dict]) -> dict:
    def rid(r: dict) -> int:
        return int(dict(r["fields"])["id"])

    out: dict[str, list] = {"schemas": [], "channels": [], "messages": [], "statistics": []}
    seen_s: set[int] = set()
    seen_c: set[int] = set()
    for r in records:
        if r["type"] == "Schema" and rid(r) not in seen_s:
            seen_s.add(rid(r))
            out["schemas"].append(r)
        elif r["type"] == "Channel" and rid(r) not in seen_c:
            seen_c.add(rid(r))
            out["channels"].append(r)
        elif r["type"] == "Message":
            out["messages"].append(r)
        elif r["type"] == "Statistics":
            out["statistics"].append(r)
    out["messages"].sort(key=lambda r: int(dict(r["fields"])["log_time"]))  # stable, as upstream
    out["schemas"].sort(key=rid)
    out["channels"].sort(key=rid)
    return out


def test_suite_is_complete() -> None:
    assert len(FILES) == 416
    assert sum(_indexed_applies(_expected(f)) for f in FILES) == 16


@pytest.mark.parametrize("mcap", FILES, ids=[f.stem for f in FILES])
def test_conformance(mcap: Path) -> None:
    doc = _expected(mcap)
    got = {"records": read_streamed(mcap)}
    assert _norm(got) == _norm({"records": doc["records"]})
    if _indexed_applies(doc):
        got_ix = read_indexed(mcap)
        assert _norm(got_ix) == _norm(_expected_indexed(doc["records"]))
