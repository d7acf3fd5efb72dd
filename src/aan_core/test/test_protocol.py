"""Protocols of blocks, the per-phase learner and the study's outcomes, against independent truth: the old
path (every trial under the controller) to the bit, a scalar re-implementation of the per-phase law, the
retention's closed form, invariants of the study (an unassisted baseline is the same under every
controller), and the effects in direction (slacking under a stiff robot, less under error-based assistance)."""
from __future__ import annotations

import dataclasses
import json
import math

import numpy as np
import pytest

from aan_core import benchmark, scenario
from aan_core import protocol as PR
from aan_core import virtual_patient as vp
from aan_core.cohort import load_cohort
from aan_core.ops import SCALAR

TASK = "benchmark-reach"

#: the task at 2 ms, not 1 ms (these gains stay stable: K dt / M_eff = 1.75 for the stiff robot's K = 50), its
#: hold 0.5 s, not 2 s (the 2-s reach whole), and
#: the shipped study's blocks shorter (8 trials, not 21), so that the unit tier keeps its minute
FAST = {"dt": 0.002, "trial_period": 2.5}


@pytest.fixture(scope="module")
def stroke():
    return load_cohort("stroke")


# --- the old path, to the bit ---------------------------------------------------------------------

@pytest.mark.parametrize("name", ["error-based", "proposed-torque"])
def test_a_training_only_protocol_gives_the_old_paths_numbers_to_the_bit(stroke, name):
    ctl = dict(benchmark.CONTROLLERS[name], **FAST)
    old = benchmark.run_chunk(stroke, 3, ctl, 0, 3, 2)       # simulate_batch, as before
    new = benchmark.run_chunk(stroke, 3, ctl, 0, 3, 2, PR.training_only(2))
    assert old["classes"] == new["classes"]
    for k in benchmark.METRICS:
        assert np.array_equal(old[k], new[k], equal_nan=True), k


def test_controllers_side_by_side_give_each_controllers_numbers_alone_to_the_bit(stroke):
    """Six controllers' studies on one batch of plants, patients and observer (one tick loop for all)
    equal each controller's study alone, in every metric and in the patient's own state; a training block
    (the laws' updates between trials) and an unassisted retention after a rest, so both the side-by-side
    controllers and the shared unassisted controller run."""
    proto = PR.Protocol("t", (PR.Block("training", "training", 2), PR.Block("retention", "retention", 1, rest=30.0)))
    ctls = {n: dict(benchmark.CONTROLLERS[n], dt=0.002, trial_period=1.0) for n in benchmark.CONTROLLERS}
    assert len(ctls) >= 6
    together = benchmark.run_side_by_side(stroke, 2, ctls, 1, 3, proto.trials, proto)
    for name, ctl in ctls.items():
        alone = benchmark.run_side_by_side(stroke, 2, {name: ctl}, 1, 3, proto.trials, proto)[name]
        assert together[name]["classes"] == alone["classes"]
        for k in list(benchmark.METRICS) + list(PR.PATIENT_STATE):
            assert np.array_equal(together[name][k], alone[k], equal_nan=True), (name, k)


def test_controllers_of_different_tasks_run_apart_each_with_its_own_unassisted_trials(stroke):
    """Two controllers of different trial periods (a task setting, outside the controller) asked side by
    side: each gets the numbers it has alone, its baseline the unassisted patients on its own task."""
    proto = PR.Protocol("t", (PR.Block("baseline", "baseline", 1), PR.Block("training", "training", 1)))
    ctls = {"short": dict(benchmark.CONTROLLERS["fixed"], dt=0.002, trial_period=1.0),
            "long": dict(benchmark.CONTROLLERS["minimal"], dt=0.002, trial_period=1.2)}
    together = benchmark.run_side_by_side(stroke, 2, ctls, 1, 3, proto.trials, proto)
    assert list(together) == ["short", "long"]
    for name, ctl in ctls.items():
        alone = benchmark.run_side_by_side(stroke, 2, {name: ctl}, 1, 3, proto.trials, proto)[name]
        for k in benchmark.METRICS:
            assert np.array_equal(together[name][k], alone[k], equal_nan=True), (name, k)
    base = [together[n]["rms_error"][:, 0] for n in ctls]
    assert not np.array_equal(base[0], base[1])


def test_controller_groups_are_as_few_as_give_every_worker_a_task_and_within_one_in_size():
    six = list("abcdef")
    assert benchmark.controller_groups(six, 1, 2) == [list("abc"), list("def")]
    assert benchmark.controller_groups(six, 1, 4) == [list("ab"), list("cd"), ["e"], ["f"]]
    assert benchmark.controller_groups(list("abcdefg"), 1, 3) == [list("abc"), list("de"), list("fg")]
    assert benchmark.controller_groups(six, 2, 2) == [six] and benchmark.controller_groups(six, 1, 16) == [[c] for c in six]
    for n in range(1, 9):
        for workers in range(1, 9):
            groups = benchmark.controller_groups(list(range(n)), 1, workers)
            assert sum(groups, []) == list(range(n)) and len(groups) == min(n, workers)
            assert max(map(len, groups)) - min(map(len, groups)) <= 1


def test_only_a_study_groups_controllers_side_by_side(stroke, monkeypatch):
    """Without a study a controller's runs are a batch of their own: a task each; a study groups them."""
    seen = []
    real = benchmark.run_side_by_side

    def spy(cohort, seed, ctls, *args, **kw):
        seen.append(tuple(ctls))
        return real(cohort, seed, ctls, *args, **kw)
    monkeypatch.setattr(benchmark, "run_side_by_side", spy)
    ctls = {n: dict(benchmark.CONTROLLERS[n], dt=0.002, trial_period=1.0) for n in ("fixed", "minimal")}
    benchmark.run(stroke, ctls, 2, 1, stream=None, scheduler="none")
    assert seen == [("fixed",), ("minimal",)]
    seen.clear()
    benchmark.run(stroke, ctls, 2, 1, stream=None, scheduler="none", protocol=PR.training_only(1))
    assert seen == [("fixed", "minimal")]


def test_a_law_broken_in_an_unassisted_trial_side_by_side_names_the_controllers_study_and_patient(stroke, monkeypatch):
    """The unassisted trials of every controller run on one free controller: its broken run (the second
    controller's second patient here) is named by that controller's study and that patient, not by a run
    past the chunk."""
    from aan_core.laws.fixed import Fixed
    ok = Fixed.stiffness

    def broken(self, j, t, s):
        k11, k12, k22 = ok(self, j, t, s)
        if len(np.atleast_1d(s[0])) != 4:
            return k11, k12, k22
        return k11, k12, np.where(np.arange(4) == 3, -1.0, k22)     # the free controller's run 3
    monkeypatch.setattr(Fixed, "stiffness", broken)
    ctls = {n: dict(benchmark.CONTROLLERS[n], dt=0.002, trial_period=1.0) for n in ("minimal", "error-based")}
    proto = PR.Protocol("t", (PR.Block("baseline", "baseline", 1), PR.Block("training", "training", 1)))
    with pytest.raises(benchmark.LawError, match=r"^controller error-based, patient 1: controller.law fixed: .*run 1 of"):
        benchmark.run(stroke, ctls, 2, proto.trials, stream=None, scheduler="none", protocol=proto)


def test_a_law_broken_side_by_side_is_named_by_its_controller(stroke, monkeypatch):
    """The fixed law broken (a plug-in's bug: k22 < 0 for the chunk's second run) in the second of two
    controllers run side by side: the benchmark names that controller, not the first, and that patient."""
    from aan_core.laws.fixed import Fixed
    ok = Fixed.stiffness

    def broken(self, j, t, s):
        k11, k12, k22 = ok(self, j, t, s)
        return k11, k12, np.where(np.arange(len(s[0])) == 1, -1.0, k22)
    monkeypatch.setattr(Fixed, "stiffness", broken)
    ctls = {"minimal": dict(benchmark.CONTROLLERS["minimal"], **FAST), "stiff": dict(benchmark.CONTROLLERS["fixed"], **FAST)}
    with pytest.raises(benchmark.LawError, match=r"^controller stiff, patient 1: controller.law fixed: K = .*run 1 of"):
        benchmark.run(stroke, ctls, 2, 2, stream=None, protocol=PR.training_only(2))


def test_without_a_protocol_the_json_has_no_new_key(tmp_path, capsys):
    out = tmp_path / "b.json"
    assert benchmark.main(["stroke", "--patients", "2", "--trials", "1", "--scheduler", "none",
                           "--controllers", "fixed", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert not {"protocol", "learner", "rankings"} & set(doc)
    assert set(doc["patients_metrics"]["fixed"]) == set(benchmark.METRICS)
    assert "outcomes" not in capsys.readouterr().out


# --- protocol files -------------------------------------------------------------------------------

def test_the_shipped_study_is_baseline_training_probes_and_retention_after_a_rest():
    p = PR.load_protocol("study")
    assert [b.condition for b in p.blocks] == ["baseline", "training", "probe", "retention"]
    assert p.blocks[-1].rest > 0 and all(b.rest == 0 for b in p.blocks[:-1])
    assert p.trials == sum(b.trials for b in p.blocks) == len(p.trial_blocks())
    assert p.mask("training").sum() == p.blocks[1].trials


def test_the_shipped_dose_is_a_therapy_sessions_200_movements_in_the_studys_order():
    p = PR.load_protocol("dose")
    assert [b.condition for b in p.blocks] == ["baseline", "training", "probe", "retention"]
    assert p.trials == 200 and p.mask("training").sum() == 180 and p.blocks[-1].rest > 0


@pytest.mark.parametrize("text, why", [
    ("blocks: []", "one top-level key 'protocol'"),
    ("protocol: {blocks: []}", "'blocks' must be a non-empty list"),
    ("protocol: {blocks: [{condition: training, trials: 2}], extra: 1}", "unknown key(s) extra"),
    ("protocol: {blocks: [{condition: warmup, trials: 2}]}", "block 1: condition 'warmup' is not one of"),
    ("protocol: {blocks: [{condition: training, trials: 0}]}", "block 1 (training): trials must be an integer >= 1"),
    ("protocol: {blocks: [{condition: training, trials: 2.5}]}", "trials must be an integer"),
    ("protocol: {blocks: [{condition: training, trials: 2}, {condition: retention, trials: 1}]}",
     "block 2 (retention): a retention block needs its rest"),
    ("protocol: {blocks: [{condition: training, trials: 2, rest: -1}]}", "rest must be a finite number"),
    ("protocol: {blocks: [{condition: training, trials: 2}, {condition: training, trials: 1}]}",
     "block 2: name 'training' is given to an earlier block"),
    ("protocol: {blocks: [{condition: baseline, trials: 2}]}", "no training block"),
    ("protocol: {blocks: [{condition: training, trials: 2, speed: 3}]}", "block 1: expected {condition"),
])
def test_a_bad_protocol_is_refused_in_one_line_naming_the_entry(tmp_path, text, why):
    path = tmp_path / "p.yaml"
    path.write_text(text)
    with pytest.raises(ValueError) as e:
        PR.load_protocol(str(path))
    assert why in str(e.value) and str(path) in str(e.value) and "\n" not in str(e.value)


@pytest.mark.parametrize("argv, why", [
    (["stroke", "--protocol", "nope"], "no protocol named 'nope'"),
    (["stroke", "--protocol", "study", "--trials", "3"], "--trials is the study's without --protocol"),
    (["stroke", "--protocol", "study", "--export", "1", "--out", "x.yaml", "--controllers", "fixed"],
     "--export writes one patient's scenario"),
])
def test_bad_protocol_arguments_get_one_line_and_exit_2(capsys, argv, why):
    assert benchmark.main(argv) == 2
    err = capsys.readouterr().err
    assert why in err and err.count("\n") == 1 and "Traceback" not in err


def test_a_malformed_protocol_file_on_the_command_line_is_one_line_exit_2(tmp_path, capsys):
    path = tmp_path / "p.yaml"
    path.write_text("protocol: {blocks: [{condition: training, trials: -3}]}")
    assert benchmark.main(["stroke", "--protocol", str(path), "--scheduler", "none"]) == 2
    err = capsys.readouterr().err
    assert "block 1 (training): trials" in err and err.count("\n") == 1


# --- rest: the model's retention over the trial intervals a rest spans ----------------------------

def _patient(model="one_state", **kw):
    sc = scenario.load(TASK)
    return dataclasses.replace(sc.patient, adaptation_model=model, **kw), sc


def test_a_rest_decays_the_learned_effort_by_the_retention_per_trial_interval():
    p, sc = _patient(adaptation_initial=(1.5, -0.5), retention=0.8, fatigue_rest=2.0)
    m = vp.PatientModel(p, sc.trial_period, SCALAR, dt=sc.dt)
    m.pause(30.0)
    n = 30.0 / (sc.trial_period + 2.0)
    assert m.u == (pytest.approx(1.5 * math.exp(n * math.log(0.8)), rel=1e-14),
                   pytest.approx(-0.5 * math.exp(n * math.log(0.8)), rel=1e-14))
    # two_state: each process by its own A^n (the habit in the slow process)
    p2, _ = _patient("two_state", adaptation_initial=(1.0, 0.0), fatigue_rest=2.0)
    m2 = vp.PatientModel(p2, sc.trial_period, SCALAR, dt=sc.dt)
    m2.pause(30.0)
    assert m2.u_slow[0] == pytest.approx(p2.adaptation_slow[0] ** n, rel=1e-14) and m2.u_fast[0] == 0.0
    # an integer number of intervals is the trial law without error, step by step
    m3 = vp.PatientModel(p, sc.trial_period, SCALAR, dt=sc.dt)
    m3.pause(3 * (sc.trial_period + 2.0))
    u = 1.5
    for _ in range(3):
        u = vp.adapt_one_state(u, 0.0, 0.8, p.adaptation_gain)
    assert m3.u[0] == pytest.approx(u, rel=1e-14)


# --- the per-phase learner ------------------------------------------------------------------------

def test_the_per_phase_learner_is_the_one_state_law_at_every_phase_tick():
    """A scalar re-implementation: u_{k+1}[j] = f u_k[j] + g (q_plan(t_j) − q_j), the plan the minimum jerk
    of its closed form from the trial's first pose; the torque the model gives is the same patient's
    without adaptation plus u_k(t_j)."""
    dt, T = 0.01, 0.5
    kw = dict(strength=0.5, voluntary_goal=(0.8, 0.6), voluntary_duration=0.4, retention=0.7, adaptation_gain=3.0,
              adaptation_initial=(0.2, 0.1), max_torque=1e3)
    p = dataclasses.replace(scenario.load(TASK).patient, adaptation_model="per_phase", **kw)
    none = dataclasses.replace(p, adaptation_model="none", adaptation_initial=(0.0, 0.0))
    N = int(round(T / dt))
    m, ref = vp.PatientModel(p, T, SCALAR, dt=dt), vp.PatientModel(none, T, SCALAR, dt=dt)
    u = [[0.2] * (N + 1), [0.1] * (N + 1)]
    rng = np.random.default_rng(3)
    for k in range(4):
        start = (0.05 * k, -0.02 * k)
        for j in range(N + 1):
            t = j * dt
            q = (start[0] + 0.5 * t + 0.01 * rng.normal(), start[1] + 0.3 * t * t + 0.01 * rng.normal())
            dq = (0.5, 0.6 * t)
            first = q if j == 0 else first                    # the plan starts from the trial's first pose
            got = m.at(k, t, q, dq, dt if j < N else 0.0)
            want = ref.at(k, t, q, dq, dt if j < N else 0.0)
            assert got[0] - want[0] == pytest.approx(u[0][j], abs=1e-12)
            assert got[1] - want[1] == pytest.approx(u[1][j], abs=1e-12)
            for c, goal in enumerate((0.8, 0.6)):
                tau = min(t / 0.4, 1.0)
                plan = first[c] + (goal - first[c]) * (10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5)
                u[c][j] = 0.7 * u[c][j] + 3.0 * (plan - q[c])       # for trial k + 1 (phase j is done)
        m.end_trial()
        ref.end_trial()
        for c in (0, 1):
            np.testing.assert_allclose(m.u_phase[c], u[c], rtol=0, atol=1e-12)
    assert m.effort == pytest.approx(math.sqrt(np.mean(np.square(u[0]) + np.square(u[1]))), rel=1e-12)


def test_the_per_phase_learner_without_error_decays_as_f_to_the_k_at_every_phase():
    p, sc = _patient("per_phase", adaptation_initial=(1.0, 2.0), retention=0.9)
    T, dt, D, goal = 0.5, 0.01, p.voluntary_duration, p.voluntary_goal
    m = vp.PatientModel(p, T, SCALAR, dt=dt)
    for k in range(5):
        for j in range(51):       # the patient on its own plan: e_k(t_j) = 0 at every phase
            q = tuple(vp.minimum_jerk(0.0, goal[c], D, j * dt)[0] for c in (0, 1))
            m.at(k, j * dt, q, (0.0, 0.0), dt)
        m.end_trial()
    assert np.allclose(m.u_phase[0], 0.9 ** 5, rtol=1e-13) and np.allclose(m.u_phase[1], 2 * 0.9 ** 5, rtol=1e-13)
    with pytest.raises(ValueError, match="needs dt"):
        vp.PatientModel(p, sc.trial_period, SCALAR)


def test_the_default_learner_is_unchanged_and_a_per_phase_batch_equals_each_patient_alone(stroke):
    over = dict(benchmark.CONTROLLERS["error-based"], trials=2, **FAST)
    free = dict(PR.UNASSISTED, trials=2, **FAST)
    proto = PR.Protocol("t", (PR.Block("baseline", "baseline", 1), PR.Block("training", "training", 1)))
    scs = [stroke.patient(1, i, over)[1] for i in range(2)]
    frees = [stroke.patient(1, i, free)[1] for i in range(2)]
    together, own = PR.run_study(scs, frees, proto, "per_phase")
    eff = own["learned_effort"]
    for b in range(2):
        alone, own1 = PR.run_study(scs[b:b + 1], frees[b:b + 1], proto, "per_phase")
        eff1 = own1["learned_effort"]
        assert np.array_equal(eff1[0], eff[b])              # to the bit: B = 1 sums its ticks as B = 2 does
        for x, y in zip(alone[0], together[b]):
            assert x.rms_error == y.rms_error
    # the per-phase learner is another patient: its effort differs from the per-trial one after a trial
    eff_trial = PR.run_study(scs, frees, proto, "per_trial")[1]["learned_effort"]
    assert np.all(eff_trial[:, 0] == 0) and np.all(eff[:, 0] == 0) and not np.allclose(eff_trial[:, 1], eff[:, 1])
    with pytest.raises(ValueError, match="needs patient.adaptation.model one_state"):
        PR.run_study([s.replace(patient__adaptation__model="two_state") for s in scs],
                     [s.replace(patient__adaptation__model="two_state") for s in frees], proto, "per_phase")


# --- the study: invariants and the effects in direction ------------------------------------------

@pytest.fixture(scope="module")
def study(stroke, tmp_path_factory):
    f = tmp_path_factory.mktemp("protocol") / "short.yaml"
    f.write_text("protocol:\n  blocks:\n    - {condition: baseline, trials: 2}\n    - {condition: training, trials: 4}\n"
                 "    - {condition: probe, trials: 1}\n    - {condition: retention, trials: 1, rest: 60.0}\n")
    proto = PR.load_protocol(str(f))
    ctls = {c: dict(benchmark.CONTROLLERS[c], **FAST) for c in ("fixed", "error-based")}
    # the unassisted trials take the controllers' task settings (FAST's dt and trial period) themselves
    res = benchmark.run(stroke, ctls, 6, proto.trials, seed=0, scheduler="none", stream=None, protocol=proto)
    return proto, ctls, res


def test_the_baseline_is_the_same_patients_unassisted_under_every_controller(study):
    proto, ctls, res = study
    m = proto.mask("baseline")
    a, b = (res[c] for c in ctls)
    for k in ("rms_error", "learned_effort", "work_share"):
        assert np.array_equal(a[k][:, m], b[k][:, m]), k
    # unassisted: the robot does no positive work beyond the limb's weight, the patient all of it
    assert np.allclose(a["work_share"][:, m], 1.0)
    # the patients arrive at training with what the baseline taught them (the effort starts at zero)
    first = np.flatnonzero(proto.mask("training"))[0]
    assert np.all(a["learned_effort"][:, 0] == 0) and np.all(a["learned_effort"][:, first] > 0)


def test_outcomes_are_the_block_means_of_each_patient(study):
    proto, ctls, res = study
    oc = PR.outcomes(res["fixed"]["rms_error"], res["fixed"], proto)
    e = res["fixed"]["rms_error"]
    idx = np.array(proto.trial_blocks())
    for k, b in enumerate(proto.blocks):
        assert np.allclose(oc[f"{b.condition}_error"], e[:, idx == k].mean(axis=1), rtol=1e-14)
    assert np.allclose(oc["probe_gain"], oc["baseline_error"] - oc["probe_error"], rtol=1e-14)
    # the patient's own state: fresh at the study's start, its capacity the last training trial's
    train = np.flatnonzero(proto.mask("training"))
    cap, capped = res["fixed"]["capacity"], res["fixed"]["capped"]
    assert np.all(cap[:, 0] == 1.0) and np.all((cap > 0) & (cap <= 1)) and np.all((capped >= 0) & (capped <= 1))
    assert np.array_equal(oc["capacity_last"], cap[:, train[-1]])
    assert np.allclose(oc["capped_training"], capped[:, train].mean(axis=1), rtol=1e-14)


def test_the_capped_share_of_a_batch_is_each_patients_alone_whether_or_not_it_tires(stroke):
    """A batch tires if any of its patients does: a patient without fatigue counts no capped state in it,
    as alone, though it asks more than its maximum torque (2 N·m)."""
    proto = PR.Protocol("t", (PR.Block("training", "training", 2),))
    over = dict(benchmark.CONTROLLERS["fixed"], trials=2, **FAST) | {"patient.max_torque": 2.0}
    scs = [stroke.patient(1, i, over | {"patient.fatigue.rate": r})[1] for i, r in ((0, 0.0), (1, 0.02))]
    frees = [stroke.patient(1, i, dict(PR.UNASSISTED, trials=2, **FAST))[1] for i in range(2)]
    _, both = PR.run_study(scs, frees, proto)
    for b in range(2):
        _, alone = PR.run_study(scs[b:b + 1], frees[b:b + 1], proto)
        assert np.array_equal(alone["capped"][0], both["capped"][b]), b
    assert np.all(both["capped"][0] == 0.0) and np.all(both["capped"][1] > 0.0)


def test_a_studys_figures_add_the_patients_own_state(study, tmp_path):
    proto, ctls, res = study
    paths = benchmark.plot(res, benchmark.summarise(res, ctls, proto), ctls, str(tmp_path), None, None, proto)
    assert paths[-1].endswith("patient_state.png") and (tmp_path / "patient_state.png").stat().st_size > 10_000


def test_a_stiff_robot_lets_the_cohort_slack_and_error_based_assistance_less(study):
    proto, ctls, res = study
    train = np.flatnonzero(proto.mask("training"))
    change = {c: res[c]["learned_effort"][:, train[-1]].mean() - res[c]["learned_effort"][:, train[0]].mean()
              for c in ctls}
    assert change["fixed"] < 0                        # slacking: the learned effort falls in training
    assert change["fixed"] < change["error-based"]    # error-based assistance with forgetting: it falls less


def test_the_table_says_how_the_learning_outcome_ranks_the_controllers(study, capsys):
    proto, ctls, res = study
    summary = benchmark.summarise(res, ctls, proto)
    rank = benchmark.rankings(summary)
    for k in benchmark.RANKED:
        means = [summary[c]["outcomes"][k]["mean"] for c in rank[k]]
        assert means == sorted(means)
    assert rank["differs"]["probe_error"] == (rank["probe_error"] != rank["training_error"])
    text = benchmark.table(summary, [])
    word = "differently from in-training error" if rank["differs"]["probe_error"] else "as in-training error does"
    assert f"probe error ranks the controllers {word}" in text
    assert "baseline error (rad)" in text and "per block: learned effort (N·m)" in text
