"""The MCAP conformance suite (416 files) read through statemerge's reader layer.

The files are vendored in ``tests/data/mcap-conformance/`` (MIT, see its LICENSE and README), so a
plain clone runs all 416; the test list comes from ``SHA256SUMS.mcap.txt``, so a missing or altered
file fails (never skips).

Streamed read: every record in file order, into chunks, MessageIndex left out, must equal the
``records`` of the expected .json.  Indexed read (summary + chunk index, as upstream's Python
indexed runner): only where upstream applies it -- variants with ch, chx, mx, rch, rsh and at
least one Message; the expected value is built from ``records`` as upstream's runner does.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import pytest

from statemerge.datasets.mcap_io import read_indexed, read_streamed

SUITE = Path(__file__).resolve().parent / "data" / "mcap-conformance"
SUMS = {SUITE / name: digest for digest, name in
        (line.split(maxsplit=1) for line in (SUITE / "SHA256SUMS.mcap.txt").read_text().splitlines() if line.strip())}
FILES = sorted(SUMS)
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
    assert sorted(SUITE.glob("data/*/*.mcap")) == FILES  # nothing missing, nothing unlisted
    assert (SUITE / "LICENSE").read_text().startswith("MIT License")
    assert sum(_indexed_applies(_expected(f)) for f in FILES) == 16


@pytest.mark.parametrize("mcap", FILES, ids=[f.stem for f in FILES])
def test_conformance(mcap: Path) -> None:
    assert hashlib.sha256(mcap.read_bytes()).hexdigest() == SUMS[mcap], f"{mcap} differs from SHA256SUMS.mcap.txt"
    doc = _expected(mcap)
    got = {"records": read_streamed(mcap)}
    assert _norm(got) == _norm({"records": doc["records"]})
    if _indexed_applies(doc):
        got_ix = read_indexed(mcap)
        assert _norm(got_ix) == _norm(_expected_indexed(doc["records"]))
