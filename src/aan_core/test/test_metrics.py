"""Trial metrics (eq. 4) from recorded data equal the controller's summaries exactly; the controller's
law and batch constructor."""
from __future__ import annotations

import numpy as np
import pytest

from aan_core import offline, plain, scenario
from aan_core.controller import AANController
from aan_core.metrics import nearest_rank, stiffness_cost_integral, trial_metrics
from aan_core.ops import ARRAY
from aan_core.robot import link_constants

SHORT = {"trial_period": 1.0, "trials": 3}
KEYS = ("tracking_error", "final_position", "cost_p", "mean_interaction_torque", "mean_estimated_torque",
        "mean_stiffness", "final_stiffness", "cost_c", "cost")


def _recorded(name, overrides=SHORT):
    """A run with every tick traced, and per trial the inputs a bag gives trial_metrics (float tuples)."""
    sc = scenario.load(name, overrides)
    res = offline.simulate(sc, traces=True, trace_stride=1)
    tr, g, stride = res.traces, sc.ticks, sc.sample_stride
    qd, dqd, _ = sc.reference.at(g.N * sc.dt)
    inputs = []
    for i in range(g.trials):
        ticks = range(g.tick_at(i, 0), g.tick_at(i, g.N) + 1)
        rows = lambda key, sel: [tuple(float(x) for x in tr[key][n]) for n in sel]
        end = g.tick_at(i, g.N)
        inputs.append(dict(q=rows("q", [end])[0], dq=rows("dq", [end])[0], qd=qd, dqd=dqd,
                           K_ticks=rows("K", ticks), K_samples=rows("K", ticks[::stride]),
                           tau_samples=rows("tau_i", ticks[::stride]), hat_samples=rows("tau_hat", ticks[::stride]),
                           dt=sc.dt))
    return sc, res, inputs


@pytest.mark.parametrize("name", ["paper-3.2", "paper-3.3", "paper-3.4-aan"])
def test_metrics_from_the_recorded_ticks_equal_the_controllers_summaries_exactly(name):
    sc, res, inputs = _recorded(name)
    k = link_constants(sc.robot)
    for summary, given in zip(res.trials, inputs):
        got = trial_metrics(k, w=summary.w, **given)
        assert set(got) == set(KEYS)
        for key in KEYS:
            want = np.asarray(getattr(summary, key), dtype=float)
            assert np.array_equal(np.asarray(got[key], dtype=float), want), key


@pytest.mark.parametrize("name", ["paper-3.1a", "paper-3.3", "paper-3.4-minimal"])
def test_the_cost_terms_are_eq4_in_matrix_form(name):
    """V_p = ½ sᵀ M(q) s at t = T with M of the plain matrix-form model, and V_c = ½ w² ∫ ‖vec K‖² dt
    by numpy's trapezoid over every tick: an implementation independent of the component-form core."""
    sc = scenario.load(name, SHORT)
    res = offline.simulate(sc, traces=True, trace_stride=1)
    tr, g = res.traces, sc.ticks
    for i, summary in enumerate(res.trials):
        ticks = np.arange(g.tick_at(i, 0), g.tick_at(i, g.N) + 1)
        end = ticks[-1]
        s = np.asarray(tr["s"][end])
        vp = 0.5 * s @ plain._M(sc.robot, np.asarray(tr["q"][end])) @ s
        K = np.asarray(tr["K"])[ticks]
        w = sc.controller.w_initial if summary.w is None else summary.w      # eq. (31) runs with w_1
        vc = 0.5 * w * w * np.trapezoid(K[:, 0] ** 2 + 2 * K[:, 1] ** 2 + K[:, 2] ** 2, dx=sc.dt)
        assert summary.cost_p == pytest.approx(vp, rel=1e-12, abs=1e-12)
        assert summary.cost_c == pytest.approx(vc, rel=1e-12)
        assert summary.cost == pytest.approx(vp + vc, rel=1e-12)


def test_partial_inputs_give_what_they_can():
    k = link_constants(scenario.load("paper-3.1a").robot)
    assert trial_metrics(k) == {}
    got = trial_metrics(k, q=(2.0, 0.5), qd=(1.0, 0.0))
    assert got == {"final_position": (2.0, 0.5), "tracking_error": (1.0, 0.5)}
    Ks = [(1.0, 0.0, 2.0), (3.0, 1.0, 2.0)]
    got = trial_metrics(k, K_ticks=Ks, dt=0.1)                          # no w: no V_c
    assert got == {"final_stiffness": ((3.0, 1.0), (1.0, 2.0))}
    got = trial_metrics(k, K_ticks=Ks, dt=0.1, w=0.5)                   # no state: V_c but no V
    assert got["cost_c"] == pytest.approx(0.5 * 0.25 * 0.5 * 0.1 * (5.0 + 15.0))
    assert "cost" not in got
    assert "mean_stiffness" not in trial_metrics(k, K_samples=[])


def test_stiffness_cost_integral_is_the_trapezoid_of_vec_K_squared():
    dt = 0.01
    const = [(2.0, 0.5, 1.0)] * 101                                     # ‖vec K‖² = 4 + 0.5 + 1
    assert stiffness_cost_integral(const, dt) == pytest.approx(5.5 * 1.0)
    ramp = [(j * dt, 0.0, 0.0) for j in range(101)]                     # ∫ t² dt over [0, 1], trapezoid
    assert stiffness_cost_integral(ramp, dt) == pytest.approx(1 / 3 + dt * dt / 6)
    assert stiffness_cost_integral(ramp[:1], dt) == 0.0



def test_stiffness_cost_integral_sums_tick_by_tick_to_the_bit():
    """A batch, one run, irregular times, and a float entry beside (B,) arrays: the trapezoids summed one
    after the other as a loop over the ticks sums them (written here), bit for bit."""
    rng = np.random.default_rng(3)

    def loop(K, dt, times=None):
        total, last = 0.0, None
        for n, (a, b, c) in enumerate(K):
            k2 = a * a + 2.0 * b * b + c * c
            if last is not None:
                total = total + 0.5 * (dt if times is None else times[n] - times[n - 1]) * (k2 + last)
            last = k2
        return total

    for B in (None, 5):
        draw = (lambda: 50.0 * rng.standard_normal()) if B is None else (lambda: 50.0 * rng.standard_normal(B))
        K = [(draw(), draw(), draw()) for _ in range(4001)]
        times = list(np.cumsum(rng.uniform(0.0, 2e-3, 4001)))
        assert np.array_equal(stiffness_cost_integral(K, 1e-3), loop(K, 1e-3))
        assert np.array_equal(stiffness_cost_integral(K, None, times=times), loop(K, None, times))
    mixed = [(1.0 + j, np.full(3, 0.5 * j), 2.0) for j in range(50)]             # a float entry, an array one
    assert np.array_equal(stiffness_cost_integral(mixed, 1e-3), loop(mixed, 1e-3))
    ragged = [(1.0 + j, np.full(3, 0.5 * j) if j % 2 else 0.5 * j, 2.0) for j in range(50)]   # within an entry
    assert np.array_equal(stiffness_cost_integral(ragged, 1e-3), loop(ragged, 1e-3))
    one = [(1.0 + j, 0.5, 2.0) for j in range(50)]
    assert type(stiffness_cost_integral(one, 1e-3)) is float and stiffness_cost_integral(one, 1e-3) == loop(one, 1e-3)

def test_metrics_of_a_batch_equal_those_of_each_run():
    (sc, _, a), (_, _, b) = _recorded("paper-3.2", {"trials": 1}), _recorded("paper-3.1a", {"trials": 1})
    k = link_constants(sc.robot)
    stack = lambda x, y: tuple(np.array([u, v]) for u, v in zip(x, y))
    batched = {key: ([stack(x, y) for x, y in zip(a[0][key], b[0][key])] if key.endswith(("samples", "ticks"))
                     else a[0][key] if key == "dt" else stack(a[0][key], b[0][key])) for key in a[0]}
    w = np.array([0.4, 0.6])
    got = trial_metrics(k, w=w, ops=ARRAY, **batched)
    for col, given, wi in ((0, a[0], 0.4), (1, b[0], 0.6)):
        one = trial_metrics(k, w=wi, **given)
        for key in KEYS:
            pick = np.asarray(got[key], dtype=float)[..., col]
            assert np.array_equal(pick, np.asarray(one[key], dtype=float)), key


def test_law_is_what_command_applies_without_fault():
    sc = scenario.load("paper-3.4-aan", SHORT)
    ctl = AANController(sc)
    q, dq, hat = (2.0, 0.3), (0.5, -0.2), (1.0, 0.1)
    for j in (0, 7, sc.steps_per_trial):
        tau, K, s, limited = ctl.impedance(j, j * sc.dt, q, dq, hat)
        assert ctl.command(j, q, dq, hat) == (tau, K, s)
        assert limited is False


def test_batch_constructor_makes_the_controllers_state_arrays():
    sc = scenario.load("paper-3.4-minimal", SHORT)
    ctl = AANController(sc, ARRAY, batch=3)
    c = sc.controller
    for x, want in ((ctl.w, c.w_initial), (ctl.w_prev, c.w_initial), (ctl.law.K_k, c.law_params.initial_stiffness)):
        assert isinstance(x, np.ndarray) and x.shape == (3,) and np.all(x == want)
    sc = scenario.load("paper-3.4-aan", SHORT)            # the paper's law keeps K(t - T) by phase
    memory = AANController(sc, ARRAY, batch=3).law.memory.values
    assert len(memory) == sc.steps_per_trial + 1
    assert all(m.shape == (3,) for m in memory[0])
    with pytest.raises(ValueError, match="ARRAY"):
        AANController(sc, batch=3)


def test_nearest_rank_is_the_value_at_floor_q_n():
    xs = list(range(10, 110, 10))                  # 10 values
    assert nearest_rank(xs, 0.5) == 60 and nearest_rank(xs, 0.99) == 100 and nearest_rank(xs, 0.0) == 10
    assert nearest_rank([7], 0.99) == 7 and nearest_rank([], 0.5) is None


def test_the_potential_energy_is_zero_hanging_and_its_gradient_is_gravity():
    from aan_core.robot import gravity, potential_energy
    k = link_constants(scenario.load("benchmark-reach").robot)
    assert potential_energy(k, 0.0, 0.0) == 0.0
    h = 1e-6
    for q in ((0.3, -0.2), (0.8, 0.6), (-1.1, 2.0)):
        g = gravity(k, *q)
        d1 = (potential_energy(k, q[0] + h, q[1]) - potential_energy(k, q[0] - h, q[1])) / (2 * h)
        d2 = (potential_energy(k, q[0], q[1] + h) - potential_energy(k, q[0], q[1] - h)) / (2 * h)
        assert (d1, d2) == pytest.approx(g, rel=1e-7, abs=1e-9)


def test_sparc_is_taken_on_the_handle_speed_over_the_movement_until_it_has_stopped():
    """The speed behind SPARC: ‖J(q) q̇‖, the time derivative of the handle's position (a finite difference
    along a path); its window: the planned movement (the minimum-jerk reference's duration; the whole trial
    for a reference without a movement), then until the speed first falls below 5 % of its peak."""
    from aan_core.metrics import MOVEMENT_STOPPED, movement_window
    from aan_core.robot import handle_position
    sc = scenario.load("benchmark-reach")
    ctl = AANController(sc)
    assert ctl.movement_end(4.0) == 2.0 and ctl.movement_end(1.5) == 1.5
    assert AANController(scenario.load("paper-3.1a")).movement_end(10.0) == 10.0
    path = lambda t: (0.3 + 0.4 * t * t, -0.2 + 0.5 * np.sin(t))           # noqa: E731
    rate = lambda t: (0.8 * t, 0.5 * np.cos(t))                            # noqa: E731
    h = 1e-6
    for t in (0.1, 0.9, 1.7):
        a, b = handle_position(sc.robot, *path(t - h)), handle_position(sc.robot, *path(t + h))
        want = np.hypot(b[0] - a[0], b[1] - a[1]) / (2 * h)
        assert ctl.movement_speed(path(t), rate(t)) == pytest.approx(want, rel=1e-7)
    # a bell of 1 s at 100 Hz, a lagging one still at 30 % of its peak at 1 s, a hold's tremor after both
    fs, n = 100.0, 300
    t = np.arange(n) / fs
    bell = np.where(t < 1.0, np.sin(np.pi * t) ** 2, 0.0) + 0.02 * np.abs(np.sin(40 * t))
    lag = np.where(t < 1.4, np.sin(np.pi * t / 1.4) ** 2, 0.0) + 0.02 * np.abs(np.sin(40 * t))
    both = movement_window(np.stack([bell, lag], axis=1), fs, np.array([1.0, 1.0]))
    for col, x in enumerate((bell, lag)):
        first = next(k for k in range(n) if t[k] >= 1.0 - 1e-12 and x[k] < MOVEMENT_STOPPED * x.max())
        assert np.array_equal(both[:first, col], x[:first]) and not both[first:, col].any()
        assert np.array_equal(movement_window(x, fs, 1.0), both[:, col])     # alone: the same
    assert t[next(k for k in range(n) if both[k:, 1].max() == 0)] > 1.3         # the lagging one is not cut at 1 s
