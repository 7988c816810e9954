"""The ``ingest`` stage: an MCAP log (simulator or robot) -> the canonical trace.

Wiring (experiment config)::

    [experiments.demo.nodes.ingest]
    stage  = "ingest"
    inputs = { log = "explore.log" }              # a simulator's Mcap() output, or "file:logs/run1.mcap",
                                                  # "file:logs/" (folder of .mcap), "file:bags/run1" (ROS 2 bag)
    params = { mapping = "@sources.benchmark", align = "hold", tolerance_ms = 50.0, recover = false }

Outputs: ``trace`` (TRACE, what learners read), ``truth`` (TRUTH, ground truth named in the
mapping's ``truth`` section; empty when there is none; evaluation stages only) and ``report``
(JSON: topics mapped, message counts, and in recover mode what was lost).  The mapping format is
documented in :mod:`statemerge.datasets.mapping`.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Any

import pyarrow as pa

from statemerge.datasets.mapping import check_mapping, ingest_source
from statemerge.datasets.mcap_io import resolve_source
from statemerge.datasets.mcap_writer import DISCRETE_MAPPING, discrete_trace_mcap
from statemerge.pipeline import FILE, Input, Json, Param, Table, stage
from statemerge.schemas.trace import TRACE, TRUTH


def _example() -> tuple[dict[str, Any], dict[str, Any]]:
    t = [1_000_000_000 + 100_000_000 * k for k in range(6)]
    log = discrete_trace_mcap([0, 0, 0, 1, 1, 1], t, ["f", "l", None, "f", "r", None], [0, 1, 2, 2, 1, 0],
                              reward=[None, None, 1.0, None, None, 1.0], state=[0, 1, 2, 2, 1, 0])
    return {"log": log}, {"mapping": DISCRETE_MAPPING}


def _empty_truth() -> pa.Table:
    return pa.table({f.name: pa.array([], type=f.type) for f in TRUTH.fields})


@stage(
    name="ingest",
    kind="source",
    inputs={"log": Input(FILE, doc="an .mcap file, a folder of .mcap files, or a ROS 2 bag folder")},
    params=[
        Param("mapping", dict, default=DISCRETE_MAPPING, check=check_mapping,
              doc='source mapping (see statemerge.datasets.mapping), usually "@sources.NAME"'),
        Param("align", str, default="hold", choices=("hold", "nearest"),
              doc="sensor alignment: sample-and-hold at the step time, or nearest within tolerance_ms"),
        Param("tolerance_ms", float, default=50.0, gt=0.0, doc="max |dt| in ms for align = nearest"),
        Param("recover", bool, default=False,
              doc="skip the damaged parts of a truncated/corrupt log, keep every intact chunk and record the loss"),
    ],
    outputs={"trace": Table(TRACE), "truth": Table(TRUTH), "report": Json()},
    example=_example,
)
def ingest(log: Path, *, mapping: dict, align: str, tolerance_ms: float, recover: bool) -> dict:
    """Turn an MCAP log (file, folder or ROS 2 bag) into the canonical trace via a source mapping."""
    source = resolve_source(log)
    res = ingest_source(source, mapping, align=align, tolerance_ms=tolerance_ms, recover=recover)
    # the store's path of an upstream artifact is not part of the result: keep outputs byte-stable
    res.report["source"]["path"] = Path(res.report["source"]["path"]).name
    res.report["source"]["files"] = [Path(f).name for f in res.report["source"]["files"]]
    for d in res.report["lost"]:
        d["file"] = Path(d["file"]).name
        d["detail"] = d["detail"].replace(str(log), Path(log).name)
        known = "an unknown number of" if d["messages_lost"] is None else str(d["messages_lost"])
        then = ("reading resumed at byte offset " + str(d["resumed_at"]) if d["resumed_at"] is not None
                else "nothing intact after it")
        warnings.warn(f"{d['file']}: {d['kind']} damage at byte offset {d['offset']}: lost {d['bytes_lost']} bytes "
                      f"and {known} messages ({d['salvaged_messages']} salvaged from inside it); {then}",
                      stacklevel=1)
    meta = {"topics_mapped": {t: v["roles"] for t, v in res.report["topics_mapped"].items()},
            "steps": res.report["steps"], "episodes": res.report["episodes"], "lost": res.report["lost"]}
    return {"trace": res.trace, "truth": res.truth if res.truth is not None else _empty_truth(),
            "report": res.report, "_meta": meta}
