"""The control-law registry and its contract (aan_core.laws): discovery refuses a broken module, a nameless
law and two laws of one name in one line; every law module imports first in a fresh interpreter (no import
circle through the registry); a law whose K breaks Lemma 1's premise stops the run naming it; the clocked
controller does not start a trial over a running one; a controllers file is checked whole at load."""
from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from aan_core import benchmark, cli, laws, scenario
from aan_core.controller import AANController, ClockedAANController
from aan_core.laws import LAWS, Law, LawError, TimeSchedule
from aan_core.schema import param

SHORT = {"dt": 0.002, "trial_period": 0.2, "trials": 2}


def _package(tmp_path, modules: dict):
    name = "mylaws_" + "".join(c if c.isalnum() else "_" for c in tmp_path.name)    # one package per test
    pkg = tmp_path / name
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    for module, text in modules.items():
        (pkg / f"{module}.py").write_text(text)
    sys.path.insert(0, str(tmp_path))
    return [str(pkg)], name


GOOD = "from aan_core.laws.base import Law\nclass Good(Law):\n    name = 'good'\n"


@pytest.mark.parametrize("modules, match", [
    ({"broken": "raise RuntimeError('half written')\n"}, r"module mylaws_\w+\.broken cannot be imported: RuntimeError: half"),
    ({"anon": "from aan_core.laws.base import Law\nclass Anon(Law):\n    pass\n"}, r"Anon subclasses Law but has no name"),
    ({"a": GOOD, "b": GOOD.replace("Good", "Other")}, r"two control laws are named 'good'"),
])
def test_discovery_refuses_in_one_line(tmp_path, modules, match):
    paths, package = _package(tmp_path, modules)
    try:
        with pytest.raises(ImportError, match=match) as e:
            laws._discover(paths, package)
        assert "\n" not in str(e.value)
    finally:
        sys.path.remove(str(tmp_path))


def test_an_abstract_base_is_not_a_law(tmp_path):
    paths, package = _package(tmp_path, {"fam": "from aan_core.laws.base import Law\nclass Base(Law):\n"
                                                 "    abstract = True\nclass Kid(Base):\n    name = 'kid'\n"})
    try:
        assert list(laws._discover(paths, package)) == ["kid"]
    finally:
        sys.path.remove(str(tmp_path))


@pytest.mark.parametrize("module", sorted(c.__module__ for c in LAWS.values()))
def test_every_law_module_imports_first_in_a_fresh_interpreter(module):
    """An import circle through the registry (a law importing aan_core.params) shows only when the law is
    the first thing imported; the import-cycle tool cannot see importlib's imports."""
    r = subprocess.run([sys.executable, "-c", f"import {module}"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr[-1500:]


def test_a_law_whose_K_is_not_psd_stops_the_run_naming_it(capsys, monkeypatch):
    class Bad(Law):
        name = "bad"

        def stiffness(self, j, t, s):
            return (-50.0 + 0.0 * s[0], 0.0, 1.0)

    sc = scenario.load("paper-3.1a", SHORT)
    ctl = AANController(sc)
    ctl.law = Bad(None)
    with pytest.raises(LawError, match=r"controller.law bad: K = \[-50, 0, 1\] N·m/rad at phase 0 s of trial 1 is not"):
        ctl.command(0, *sc.initial_state)
    nan = AANController(sc)
    nan.law = Bad(None)
    nan.law.stiffness = lambda j, t, s: (float("nan"), 0.0, 1.0)
    with pytest.raises(LawError, match="not finite"):
        nan.command(0, *sc.initial_state)


def test_in_a_batch_the_error_names_the_run_that_broke_the_contract_and_its_K():
    """Run 0 fine, run 2 not finite: the error names run 2 and its K (it named run 0's K once, a
    finite PSD matrix reported as broken)."""
    from aan_core import batch

    class Bad(Law):
        name = "bad"

        def stiffness(self, j, t, s):
            k = np.array([5.0, 5.0, float("inf"), 5.0])
            return (k + 0.0 * s[0], 0.0 * s[0], 5.0 + 0.0 * s[0])

    scs = [scenario.load("paper-3.1a", SHORT)] * 4
    ctl = batch.controller(scs, scs[0].robot, estimates=False)      # one robot for all four runs
    ctl.law = Bad(None)
    q = (np.full(4, 3.0), np.full(4, 2.0))
    dq = (np.full(4, 1.0), np.zeros(4))
    with pytest.raises(LawError, match=r"K = \[inf, 0, 5\] N·m/rad \(run 2 of the batch\) at phase 0 s of trial 1"):
        ctl.command(0, q, dq)


@pytest.mark.parametrize("K", [
    (1.0, 1.0, 1.0),                          # singular, exactly
    (1e-12, -1.0, 1e12),                      # det rounds just below zero: within the tolerance
    (-1e-12, 0.0, 3.0),                       # a diagonal entry a hair below zero: within it
    (1e200, 1e199, 1e200),                    # det overflows: PSD all the same
    (1.0, 1.0 + 1e-6, 1.0),                   # beyond the tolerance
    (-1e-6, 0.0, 1.0),
    (float("inf"), 0.0, float("inf")),        # det inf
    (1.0, float("nan"), 1.0),
])
@pytest.mark.filterwarnings("ignore:overflow encountered")        # the stiffness limit's, of K = 1e200
def test_in_a_batch_the_psd_check_passes_what_one_run_passes(K):
    """The batch's check (an exact test first, the tolerant one where it fails) passes a K among finite
    PSD ones exactly when the one-run check passes it alone."""
    from aan_core import batch

    class Given(Law):
        name = "given"

        def stiffness(self, j, t, s):                  # run 1 the K given, runs 0 and 2 a PSD one
            return tuple(np.array([d, k, d]) + 0.0 * s[0] for d, k in zip((5.0, 0.0, 5.0), K))

    class One(Law):
        name = "given"

        def stiffness(self, j, t, s):
            return K

    sc = scenario.load("paper-3.1a", SHORT)
    alone = AANController(sc)
    alone.law = One(None)
    try:
        alone.command(0, *sc.initial_state)
        want = None
    except LawError as e:
        want = e.args[0]
    scs = [sc] * 3
    ctl = batch.controller(scs, sc.robot, estimates=False)
    ctl.law = Given(None)
    q, dq = (np.full(3, sc.initial_state[0][0]), np.full(3, sc.initial_state[0][1])), \
        (np.full(3, sc.initial_state[1][0]), np.full(3, sc.initial_state[1][1]))
    if want is None:
        ctl.command(0, q, dq)
    else:
        with pytest.raises(LawError, match=r"\(run 1 of the batch\)") as e:
            ctl.command(0, q, dq)
        assert e.value.args[0].replace(" (run 1 of the batch)", "") == want


def test_the_psd_check_passes_the_papers_rank_one_updates():
    """K(0) = 0 (the printed memory) makes K = a s sᵀ, singular: rounding must not fail it."""
    sc = scenario.load("paper-3.1a", SHORT | {"controller.initial_memory": [0.0, 0.0, 0.0, 0.0], "trials": 3})
    from aan_core.offline import simulate
    assert len(simulate(sc).trials) == 3


def test_the_clocked_controller_starts_no_trial_over_a_running_one():
    ctl = ClockedAANController(scenario.load("paper-3.1a", SHORT | LEAKY))
    ctl.start(0.2)
    ctl.command_at(0.0, (3.0, 2.0), (1.0, 0.0))
    with pytest.raises(ValueError, match="trial 1 is running"):
        ctl.start(0.2)
    ctl.abort()
    ctl.start(0.2)              # after an abort it starts, from nothing the dropped trial recorded
    assert ctl.law._errors.times == []


LEAKY = {"controller.law": "leaky_error"}


def test_time_schedules_interpolate_numbers_and_refuse_combining_with_nothing():
    s = TimeSchedule.of([0.0, 1.0], [2.0, 4.0])
    assert s.at(None, 0.25) == 2.5 and s.at(None, 5.0) == 4.0
    with pytest.raises(ValueError, match="empty schedule"):
        s.combine(TimeSchedule(), lambda a, b: a)


def test_a_therapists_parameter_must_be_settable():
    with pytest.raises(ValueError, match="between_trials needs read_only=False"):
        param("x.y", "double", 1.0, "", "d", ("aan_controller",), between_trials=True)


@pytest.mark.parametrize("text, match", [
    ("controllers:\n  a: {law: proposed, parameters: {controller.law: fixed}}\n", "the law is its 'law:'"),
    ("controllers:\n  a: {law: proposed, parameters: {fixed.stiffness: [1, 0, 0, 1]}}\n", "belong.* another law"),
    ("controllers:\n  a: {law: fixed, parameters: {fixed.stiffness: [1, 2, 2, 1]}}\n", "positive semi-definite"),
    ("controllers:\n  1: {law: fixed}\n", "names are strings"),
    ("controllers:\n  a: {law: fixed, parameters: 0}\n", "parameters must be a mapping"),
    ("default: [[a]]\ncontrollers:\n  a: {law: fixed}\n", "'default' must list"),
    ("controllers:\n  a: {law: nope}\n", "'nope' is not allowed"),
    ("controllers:\n  a: {law: fixed, parameters: {trials: 3}}\n", "not a parameter of the controller alone"),
])
def test_a_controllers_file_is_checked_whole_at_load(tmp_path, text, match):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match) as e:
        benchmark.load_controllers(str(path))
    assert str(e.value).startswith(f"{path}: ") and "\n" not in str(e.value)


def test_offline_with_a_broken_law_is_one_line_exit_2(capsys, monkeypatch):
    import aan_core.laws.fixed as fixed
    monkeypatch.setattr(fixed.Fixed, "stiffness", lambda self, j, t, s: (1.0, 5.0, 1.0))
    assert cli.main(["offline", "paper-3.1a", "--set", "controller.law=fixed", "--set", "trials=1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: controller.law fixed: K = [1, 5, 1]"), err


def test_the_leaky_law_learns_from_the_limited_K_and_by_the_clock_from_the_times_that_came():
    """With the stiffness limit binding, K_{i+1} is built from the K trial i ran with (after the limit); by
    the clock with jittered states its schedule is the formula at the times the states came."""
    sc = scenario.load("paper-3.1a", SHORT | LEAKY | {"limits.stiffness": 8.0, "leaky_error.gain": 50.0})
    ctl = AANController(sc)
    from aan_core.offline import simulate
    res = simulate(sc, traces=True, trace_stride=1)
    n = sc.steps_per_trial + 1
    K = res.traces["K"].reshape(sc.trials, n, 3)
    assert res.trials[1].stiffness_limited_ticks > 0 and K[1].max() <= 8.0 + 1e-9
    del ctl
    clocked = ClockedAANController(sc)
    rng = np.random.default_rng(5)
    clocked.start(sc.trial_period)
    t, q, dq = 0.0, (3.0, 2.0), (1.0, 0.0)
    while True:
        _, Kt, _, ended = clocked.command_at(t, q, dq)
        if ended:
            break
        clocked.observe_interaction_at(t, (10.0, 0.0))
        q = (q[0] - 0.01, q[1] + 0.005)
        t += sc.dt * rng.uniform(0.7, 1.3)
    ran, errors = clocked.ran, clocked.law._errors
    clocked.finish_trial()
    r, g = 0.9, 50.0
    nxt = clocked.law.K
    assert nxt.times == ran.times
    for tk, Kk, ek, got in zip(ran.times, ran.values, errors.values, nxt.values):
        np.testing.assert_allclose(got, (r * Kk[0] + g * ek[0], r * Kk[1], r * Kk[2] + g * ek[1]), rtol=1e-12)


def test_a_diverging_plant_is_the_plants_error_not_the_laws():
    """dt = 25 ms makes paper-3.1a diverge: K grows with the state past 1e200 (finite, PSD), and its test on
    K scaled by its largest entry cannot overflow; the run ends with the plant's DivergenceError."""
    from aan_core.offline import simulate
    from aan_core.robot_sim import DivergenceError
    sc = scenario.load("paper-3.1a", {"dt": 0.025, "trial_period": 1.0, "trials": 2, "metrics.sample_period": 0.025})
    with pytest.raises(DivergenceError):
        simulate(sc)


def test_the_benchmark_names_the_controller_and_the_cohorts_patient_of_a_broken_law(monkeypatch):
    """A chunk's run 1 broke the law: the benchmark says which controller and which patient of the
    cohort (the chunk starting at 2: patient 3); the run index survives pickling (a Dask worker's error)."""
    import pickle

    from aan_core import benchmark
    e = pickle.loads(pickle.dumps(LawError("controller.law x: K = ...", 1, group=1)))
    assert e.run == 1 and e.group == 1 and str(e) == "controller.law x: K = ..."

    def broken(cohort, seed, controllers, start, stop, *a):
        if start == 2 and list(controllers) == ["minimal"]:     # without a study: a controller a task
            raise LawError("controller.law minimal: K = [-1, 0, -1] N·m/rad (run 1 of the batch) ...", 1, group=0)
        return {c: {} for c in controllers}
    monkeypatch.setattr(benchmark, "run_side_by_side", broken)
    with pytest.raises(LawError, match=r"^controller minimal, patient 3: controller.law minimal: K = \[-1, 0, -1\]"):
        benchmark.run(None, {"fixed": {}, "minimal": {}}, 4, 1, chunk=2, stream=None)
