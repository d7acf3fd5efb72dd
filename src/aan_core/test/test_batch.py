"""The vectorised batch runner is the scalar core run B times at once: same numbers, any mix of presets."""
from __future__ import annotations

import io

import numpy as np
import pytest

from aan_core import batch, scenario

SHORT = {"trial_period": 1.0, "trials": 2}


def _assert_same(a, b, tol=1e-10):
    assert len(a.trials) == len(b.trials)
    for ta, tb in zip(a.trials, b.trials):
        np.testing.assert_allclose(ta.tracking_error, tb.tracking_error, rtol=tol, atol=tol)
        np.testing.assert_allclose(ta.mean_interaction_torque, tb.mean_interaction_torque, rtol=tol, atol=tol)
        np.testing.assert_allclose(ta.mean_stiffness, tb.mean_stiffness, rtol=tol, atol=tol)
        assert ta.cost == pytest.approx(tb.cost, rel=tol, abs=tol)
        assert (ta.w is None) == (tb.w is None)
        if ta.w is not None:
            assert ta.w == pytest.approx(tb.w, rel=tol)


def test_batch_equals_scalar_runs(run):
    scs = [scenario.load(n, SHORT) for n in ("paper-3.1a", "paper-3.1b")]   # one structure, two w
    for sc, got in zip(scs, batch.simulate_batch(scs)):
        _assert_same(got, run(sc.name, SHORT))


def test_sweep_groups_mixed_structures_and_keeps_the_order(run):
    names = ["paper-3.2", "paper-3.1a", "paper-3.4-minimal", "paper-3.4-aan", "paper-3.3"]
    scs = [scenario.load(n, SHORT) for n in names]
    for n, got in zip(names, batch.sweep(scs, stream=io.StringIO())):
        _assert_same(got, run(n, SHORT))


def test_simulate_batch_refuses_mixed_structure_naming_the_key():
    scs = [scenario.load(n, SHORT) for n in ("paper-3.4-aan", "paper-3.4-minimal")]
    with pytest.raises(ValueError, match="controller.law"):
        batch.simulate_batch(scs)


def test_grid_is_the_cartesian_product_and_each_point_equals_its_scalar_run(run):
    base = scenario.load("paper-3.1a", SHORT)
    pts = batch.grid(base, {"interaction_factor.initial": [0.3, 0.5], "controller.gamma": [0.5, 2.0]})
    assert len(pts) == 4
    seen = {(p.values["interaction_factor.initial"], p.values["controller.gamma"]) for p in pts}
    assert seen == {(0.3, 0.5), (0.3, 2.0), (0.5, 0.5), (0.5, 2.0)}
    out = batch.sweep(pts, batch_size=3, stream=io.StringIO())      # two batches: 3 + 1
    for p, got in zip(pts, out):
        over = dict(SHORT, **{"interaction_factor.initial": p.values["interaction_factor.initial"],
                             "controller.gamma": p.values["controller.gamma"]})
        _assert_same(got, run("paper-3.1a", over))
