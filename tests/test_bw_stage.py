"""The baum_welch and sga learner stages: outputs round-trip and agree with the algorithms."""

from __future__ import annotations

import numpy as np
import pytest

from statemerge.algorithms.baum_welch import log_likelihood
from statemerge.algorithms.pomdp import from_table
from statemerge.stages._shared import example_trace, read_trace
from statemerge.stages.baum_welch import baum_welch_stage
from statemerge.stages.sga import sga_stage


@pytest.mark.parametrize("which", ["baum_welch", "sga"])
def test_learner_stage_outputs(which):
    trace = example_trace()
    if which == "baum_welch":
        out = baum_welch_stage.func(trace, k=2, n_restarts=3, tol=0.0, max_iter=15, seed=1)
    else:
        out = sga_stage.func(trace, k=2, n_restarts=3, tol=0.0, max_iter=15, seed=1, eta=0.05)
    model = from_table(out["model"])
    model.check()
    ta = read_trace(trace).trace
    assert model.action_labels == list(ta.action_labels) == ["a1", "a2"]
    assert model.obs_labels == list(ta.obs_labels)
    hist = out["history"]
    assert hist["restart"].n_unique() == 3
    best = hist.filter(hist["best"])
    assert best["restart"].n_unique() == 1
    # The last history entry of the best restart is the likelihood of the returned model.
    ll = log_likelihood(model, ta.obs, ta.act, ta.lengths)
    assert ll == pytest.approx(best["loglik"][-1], abs=1e-6)
    if which == "baum_welch":
        assert np.all(np.diff(best["loglik"].to_numpy()) >= -1e-9)
    labels = out["labels"]
    assert labels.height == trace.height
    assert set(labels["state"].unique().to_list()) <= {0, 1}


def test_missing_action_inside_episode_is_an_input_error():
    from statemerge.pipeline import InputError

    trace = example_trace()
    bad = trace.with_columns(trace["action"].scatter(2, None))
    assert bad["action"][2] is None
    with pytest.raises(InputError, match="episode 0, step 2"):
        baum_welch_stage.func(bad, k=2, n_restarts=1, tol=0.0, max_iter=2, seed=0)
