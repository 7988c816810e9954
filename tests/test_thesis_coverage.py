"""The thesis coverage page (docs/thesis-coverage.md) cannot go stale: see tools/thesis_coverage.py."""

from __future__ import annotations

import sys
from pathlib import Path

TOOLS = Path(__file__).resolve().parents[1] / "tools"
sys.path.insert(0, str(TOOLS))
import thesis_coverage as tc  # noqa: E402

sys.path.remove(str(TOOLS))


def test_every_thesis_item_is_listed_once() -> None:
    ids = [it.id for it in tc.COVERAGE]
    assert len(ids) == len(set(ids)), "an item is listed twice"
    assert set(ids) == set(tc.THESIS_IDS)
    text = tc.thesis_text()
    if text is not None:  # CI has the thesis beside the repository; a plain clone uses the recorded list
        assert tc.thesis_ids(text) == set(tc.THESIS_IDS)


def test_every_reference_resolves() -> None:
    assert tc.broken_references() == []


def test_a_broken_reference_is_caught() -> None:
    bad = (tc.Item("Table 9.9", "x", "built", ("py:statemerge.algorithms.smtc.NoSuch", "stage:nosuch")),
           tc.Item("Table 9.8", "y", "not built", ("file:README.md",)))
    assert len(tc.broken_references(bad)) == 3


def test_the_page_is_current() -> None:
    assert tc.PAGE.read_text() == tc.render(), "run: python tools/thesis_coverage.py"
