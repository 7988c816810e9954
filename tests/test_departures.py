"""The one list of departures from the thesis: complete, well formed, and the README block is current."""

import subprocess
import sys

from conftest import REPO
from statemerge.departures import DEPARTURES, for_experiment, render_markdown


def test_entries_are_complete():
    assert DEPARTURES
    for d in DEPARTURES:
        assert d.chapter and d.experiment and d.choice and d.thesis and d.reason, d
    text = render_markdown().lower()
    # every item the benchmark issue asks to be listed
    for needle in ("episodic", "single sequence", "uniformly random action", "limited to 6",
                   "v(s) = r(s)", "as printed", "value iteration", "0.1, advance 0.8, skip 0.1", "ties",
                   "gold", "easy 8"):
        assert needle in text, needle
    assert any(d.fitted for d in for_experiment("benchmarks"))
    assert "**yes**" in render_markdown(for_experiment("benchmarks"))


def test_readme_block_is_current():
    res = subprocess.run([sys.executable, str(REPO / "tools" / "render_departures.py"), "--check"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert render_markdown() in (REPO / "README.md").read_text()
