"""The fuzzed-ingest suite in CI: a few hundred cases of every kind, in-process (the full run of
10,000+ cases, with per-case timeouts and a memory limit, is ``make reliability``)."""

from __future__ import annotations

from collections import Counter

import pytest

from bench.reliability.fuzz_ingest import KINDS, bases, boundary_cases, case_list, run_cases

PER_KIND = 40


@pytest.mark.parametrize("kind", KINDS)
def test_fuzz_kind_keeps_every_promise(kind: str) -> None:
    results = run_cases(case_list({kind: PER_KIND}))
    failures = [f"{r['case']}: {r['failure']}" for r in results if r["failure"]]
    assert not failures, failures[:5]
    seen = Counter(o.split(":")[0] for r in results for o in r["outcomes"])
    assert seen["ingest_strict"] == PER_KIND and seen["ingest_recover"] == PER_KIND


def test_the_oracle_can_fail() -> None:
    """The checks catch a reader that drops an intact chunk or keeps a changed one."""
    from bench.reliability.fuzz_ingest import Failure, _align, _check_truncation

    b = next(x for x in bases() if x.name == "zstd")
    chunks = [r for r in b.records if r.op == 0x06]
    everything = list(b.messages)
    assert _align(everything, b, set(), strict=False) == "exact"
    without_second = [m for m in everything if m not in [b.messages[k] for k in chunks[1].msgs]]
    assert _align(without_second, b, set(), strict=False) == f"lost:{len(chunks[1].msgs)}"
    changed = list(everything)
    k = chunks[0].msgs[0]
    changed[k] = (changed[k][0], changed[k][1], b"{}")
    with pytest.raises(Failure, match="CRC-protected"):
        _align(changed, b, {chunks[0].start}, strict=False)
    with pytest.raises(Failure, match="not the .* of the records complete before the cut"):
        _check_truncation(everything[:3], b, chunks[1].end)
    assert len(boundary_cases()) > 300
