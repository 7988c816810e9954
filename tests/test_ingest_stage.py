"""The ingest stage through the framework (its contract check is in test_common.py): CLI runs on
external logs, bad input -> exit 2 and no artifact, recover mode recorded in the manifest, and the
``pipeline show`` summary."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from conftest import run_cli
from statemerge.datasets.mcap_writer import (
    ACTION_SCHEMA,
    EPISODE_SCHEMA,
    PERCEPT_SCHEMA,
    REWARD_SCHEMA,
    McapLogWriter,
    discrete_trace_mcap,
)
from statemerge.pipeline.store import ArtifactStore

CONFIG = """
[pipeline]
registry = ["statemerge.registry"]
store = "artifacts"

[sources.sim]
action = { topic = "/action", field = "label", labels = ["left", "right"] }
obs = { topic = "/percept", field = "symbol" }
episode = { topic = "/episode" }
reward = { topic = "/reward", field = "reward", optional = true }
truth = { state = { topic = "/truth/state", field = "state" } }

[experiments.ing]
description = "ingest one external log"

[experiments.ing.nodes.ingest]
stage = "ingest"
inputs = { log = "file:log.mcap" }
params = { mapping = "@sources.sim", recover = RECOVER }
"""


def _trace(n: int = 40):
    ep = [k // 10 for k in range(n)]
    t = [10**9 + 10**8 * k for k in range(n)]
    act = [None if k % 10 == 9 else ("left", "right")[k % 2] for k in range(n)]
    obs = [(k * 7) % 4 for k in range(n)]
    rew = [1.0 if a is None else None for a in act]
    return ep, t, act, obs, rew, [k % 5 for k in range(n)]


def _project(tmp: Path, log: bytes, recover: bool = False) -> Path:
    (tmp / "pipeline.toml").write_text(CONFIG.replace("RECOVER", "true" if recover else "false"))
    (tmp / "log.mcap").write_bytes(log)
    return tmp


def _ingest_artifacts(proj: Path) -> list:
    root = proj / "artifacts"
    if not root.exists():
        return []
    return [a for a in ArtifactStore(root).iter_artifacts() if a.stage == "ingest"]


def test_cli_run_show_and_truth_separation(tmp_path: Path) -> None:
    ep, t, act, obs, rew, state = _trace()
    proj = _project(tmp_path, discrete_trace_mcap(ep, t, act, obs, rew, state=state))
    out = json.loads(run_cli(proj, "run", "ing", "--json", "--executor", "serial").stdout)
    assert out["ran"] == 1
    (art,) = _ingest_artifacts(proj)
    import pyarrow.parquet as pq

    trace = pq.read_table(art.file("trace")).to_pydict()
    assert trace["action"] == act and trace["obs"] == obs and trace["episode"] == ep and trace["reward"] == rew
    assert "state" not in trace
    assert pq.read_table(art.file("truth")).column("state").to_pylist() == state
    assert art.manifest["files"]["truth"]["truth"] is True and art.manifest["files"]["trace"]["truth"] is False
    report = json.loads(art.file("report").read_text())
    assert report["steps"] == 40 and report["lost"] == [] and report["source"]["files"] == ["log.mcap"]
    doc = json.loads(run_cli(proj, "show", "ing:ingest", "--json").stdout)
    summ = doc["tables"]["trace"]["summary"]
    assert summ["steps"] == 40 and summ["episodes"] == 4 and summ["actions"] == {"left": 20, "right": 16, "null": 4}
    assert summ["time_span_s"]["duration"] == pytest.approx(3.9)
    assert doc["manifest"]["meta"]["topics_mapped"]["/percept"] == ["obs"]
    text = run_cli(proj, "show", "ing:ingest").stdout
    assert "actions: {'left': 20, 'right': 16, 'null': 4}" in text and "topics_mapped" in text


def _bad_logs() -> dict[str, tuple[bytes, str]]:
    ep, t, act, obs, rew, state = _trace()
    good = discrete_trace_mcap(ep, t, act, obs, rew, state=state)
    bad_label = discrete_trace_mcap(ep, t, ["jump" if k == 3 else a for k, a in enumerate(act)], obs, rew,
                                    state=state)
    backwards = discrete_trace_mcap(ep, [t[k] if k != 5 else t[3] for k in range(len(t))], act, obs, rew,
                                    state=state)
    w = McapLogWriter()  # a log without the percept topic
    w.json_channel("/episode", EPISODE_SCHEMA)
    w.json_channel("/action", ACTION_SCHEMA)
    w.write("/episode", t[0], {"episode": 0})
    for k in range(len(t)):
        w.write("/action", t[k], {"label": act[k]})
    no_percept = w.finish()

    def log_with(topic: str, k: int, raw: bytes) -> bytes:
        """The good log, plus one raw message at step k's time."""
        w = McapLogWriter()
        for name, schema in (("/episode", EPISODE_SCHEMA), ("/percept", PERCEPT_SCHEMA), ("/action", ACTION_SCHEMA),
                             ("/reward", REWARD_SCHEMA)):
            w.json_channel(name, schema)
        for j in range(len(t)):
            if j == 0:
                w.write("/episode", t[j], {"episode": 0})
            w.write("/percept", t[j], {"symbol": obs[j]})
            if j == k:
                w.write_raw(topic, t[j], raw)
            w.write("/action", t[j], {"label": act[j]})
        return w.finish()
    return {
        "empty": (b"", "empty file (0 bytes)"),
        "garbage": (bytes(range(200, 256)) * 3, "not an MCAP file"),
        "not_mcap": (b"PAR1" + bytes(40), "looks like a Parquet file"),
        "truncated": (good[: len(good) // 2], "truncated MCAP"),
        "unknown_label": (bad_label, "unknown action label 'jump'"),
        "time_backwards": (backwards, "log time goes backwards"),
        "undecodable": (log_with("/percept", 7, b'{"symbol": 1'),
                        "topic '/percept': message at log time 1.700000000 s (1700000000 ns) (message 17 of 82 in "
                        "the chunk"),
        "nan_reading": (log_with("/reward", 4, b'{"reward": NaN}'), "field 'reward' (reward) is nan, not a finite"),
        "inf_reading": (log_with("/reward", 4, b'{"reward": -Infinity}'), "field 'reward' (reward) is -inf"),
        "missing_topic": (no_percept, "topic '/percept' (mapping field 'obs.topic') has no messages"),
    }


@pytest.mark.parametrize("kind", list(_bad_logs()))
def test_bad_input_exit_2_one_line_no_artifact(tmp_path: Path, kind: str) -> None:
    data, text = _bad_logs()[kind]
    proj = _project(tmp_path, data)
    p = run_cli(proj, "run", "ing", "--executor", "serial", check=False)
    assert p.returncode == 2, (p.stdout, p.stderr)
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in p.stderr, p.stderr
    assert text in lines[0] and "log.mcap" in lines[0], lines[0]
    assert _ingest_artifacts(proj) == []


def test_recover_mode_records_the_loss_in_the_manifest(tmp_path: Path) -> None:
    ep, t, act, obs, rew, state = _trace(400)
    full = discrete_trace_mcap(ep, t, act, obs, rew, state=state, compression="none")
    proj = _project(tmp_path, full[: len(full) // 2], recover=True)
    p = run_cli(proj, "run", "ing", "--executor", "serial", "--json")
    assert json.loads(p.stdout)["ran"] == 1
    (art,) = _ingest_artifacts(proj)
    import pyarrow.parquet as pq

    trace = pq.read_table(art.file("trace")).to_pydict()
    k = len(trace["t_ns"])
    assert 0 < k < 400 and trace["action"] == act[:k] and trace["obs"] == obs[:k] and trace["t_ns"] == t[:k]
    (lost,) = art.manifest["meta"]["lost"]
    assert lost["kind"] == "truncated" and lost["file"] == "log.mcap" and lost["bytes_lost"] > 0
    assert any("truncated damage at byte offset" in w and "nothing intact after it" in w
               for w in art.manifest["warnings"])
    assert json.loads(art.file("report").read_text())["lost"] == [lost]


def test_bad_mapping_is_a_param_error(tmp_path: Path) -> None:
    ep, t, act, obs, rew, state = _trace()
    proj = _project(tmp_path, discrete_trace_mcap(ep, t, act, obs, rew, state=state))
    cfg = proj / "pipeline.toml"
    cfg.write_text(cfg.read_text().replace('obs = { topic = "/percept", field = "symbol" }',
                                           'obs = { topic = "/percept", feild = "symbol" }'))
    p = run_cli(proj, "run", "ing", "--executor", "serial", check=False)
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1
    assert "stage 'ingest': parameter 'mapping'" in p.stderr
    assert "mapping.obs.feild: not a known key (expected one of: " in p.stderr
    assert "got string 'symbol'" in p.stderr and "(got {" not in p.stderr  # the reason quotes the value once
    assert _ingest_artifacts(proj) == []
