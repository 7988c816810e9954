"""The perimeter report over noise seeds: coordinates as columns, median and IQR per group."""

import numpy as np
import polars as pl
import pyarrow as pa

from statemerge.pipeline import Item
from statemerge.schemas.perimeter import LOCALIZATION_METRICS, PERIMETER_SUMMARY
from statemerge.stages.perimeter_report import gather, markdown


def _row(case: str, section: int, t_loc: int | None, med: float | None) -> pl.DataFrame:
    row = {"case": case, "section": section, "n_steps": 500, "period": 400, "true_period": 401.0,
           "period_err_pct": -0.25, "step_cm": 1.0, "resets": 0, "t_localize": t_loc, "t_first": 3,
           "median_err_cm": med, "mean_err_cm": med, "median_err_steps": med, "median_first_cm": 1.0,
           "median_first_steps": 1.0, "frac_under_tol": 0.9}
    return pl.from_arrow(pa.Table.from_pylist([row], schema=LOCALIZATION_METRICS.arrow))


def test_summary_columns_and_quartiles():
    t_locs = [10, 40, 20, 90, None]
    items = [Item({"setting": {"name": "office5_v9"}, "emission": "vonmises", "seed": {"n": k, "train": 1}},
                  _row("b", 100, t, None if t is None else 0.5 * k)) for k, t in enumerate(t_locs)]
    summary = gather(items)
    assert summary.columns == PERIMETER_SUMMARY.arrow.names
    assert summary["seed"].to_list() == [0, 1, 2, 3, 4] and set(summary["setting"]) == {"office5_v9"}
    md = markdown(summary)
    q1, med, q3 = np.percentile([10, 40, 20, 90], [25, 50, 75])
    assert f"{med:.0f} [{q1:.0f}, {q3:.0f}] (1 none)" in md
    assert "| office5_v9 | vonmises | b | 100 | 5 |" in md
    # median steps after t_loc: seeds 0..3 -> 0, 0.5, 1, 1.5 are all <= 2; seed 4 never localized
    assert md.split("## Departures")[0].rstrip().endswith("| 0.80 | 1.00 |")
