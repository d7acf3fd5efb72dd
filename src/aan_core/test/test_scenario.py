"""Scenario loading and validation, the reference trajectory and the patient's torque profiles."""
from __future__ import annotations

import math
import re

import numpy as np
import pytest
import yaml

from aan_core import batch, cli, offline, patient, report, scenario
from aan_core import params as P
from aan_core.observer import ObserverParams
from aan_core.robot import TwoLinkParams
from aan_core.scenario import ScenarioError


def _fails(overrides, *needles, name="paper-3.1a"):
    with pytest.raises(ScenarioError) as exc:
        scenario.load(name, overrides)
    msg = str(exc.value)
    for n in needles:
        assert n in msg, f"{n!r} not in {msg!r}"
    return msg


@pytest.mark.parametrize("w", [0, 1, 1.5, -0.2])
def test_w_outside_open_unit_interval(w):
    _fails({"interaction_factor.initial": w}, "interaction_factor.initial", "(0.0, 1.0)")


@pytest.mark.parametrize("gamma", [0, 0.0, -1])
def test_gamma_must_be_positive(gamma):
    _fails({"controller.gamma": gamma}, "controller.gamma", "(0.0, 100.0]")


def test_unknown_key():
    _fails({"controller.gama": 0.1}, "controller.gama", "unknown")


def test_a_run_beyond_the_tick_bound_is_refused_at_once_unless_the_bound_is_raised():
    """trials 99999 x trial_period 1e5 s at 1 ms is 1e13 ticks: refused before any work, naming the
    bound; raising limits.max_ticks admits it (built, not run)."""
    big = {"trials": 99999, "trial_period": 1e5}
    with pytest.raises(ScenarioError, match=r"9,999,900,099,999 ticks .* beyond limits\.max_ticks = 100,000,000"):
        scenario.load("paper-3.1a", big)
    assert scenario.load("paper-3.1a", big | {"limits.max_ticks": 10**14}).trials == 99999


def test_trial_period_not_a_multiple_of_dt():
    _fails({"trial_period": 10.0005}, "trial_period", "dt", "0.001")


def test_sample_period_must_divide_the_trial():
    _fails({"metrics.sample_period": 0.03}, "metrics.sample_period", "trial_period")


@pytest.mark.parametrize("key,value", [("controller.gamma", math.nan), ("dt", math.inf),
                                       ("patient.torque", [math.nan, 0.0])])
def test_nan_or_inf_value(key, value):
    rng = P.BY_NAME[key].range_text()
    _fails({key: value}, key, "finite", rng)


@pytest.mark.parametrize("key,value,length", [("initial.q", [1.0, 2.0, 3.0], 2), ("observer.A", [0.0, 0.0], 4),
                                              ("controller.initial_memory", [1.0, 0.0, 1.0], 4)])
def test_wrong_array_length(key, value, length):
    _fails({key: value}, key, f"expected {length} values", f"length {length}")


@pytest.mark.parametrize("mem", [[1.0, 0.5, 0.0, 1.0], [1.0, 2.0, 2.0, 1.0], [-1.0, 0.0, 0.0, 1.0]],
                         ids=["non-symmetric", "indefinite", "negative"])
def test_initial_memory_must_be_symmetric_psd(mem):
    _fails({"controller.initial_memory": mem}, "controller.initial_memory", "symmetric positive semi-definite")


def test_wrong_types():
    _fails({"trials": 4.0}, "trials", "integer")
    _fails({"reset_each_trial": 1}, "reset_each_trial", "true or false")
    _fails({"controller.law": "pid"}, "controller.law", "proposed, compensated, minimal")


def test_w_outside_clamp():
    _fails({"interaction_factor.initial": 0.005}, "interaction_factor.initial", "0.01", "0.99")


def test_observer_without_stabilising_gain_or_spd_noise():
    _fails({"observer.Q_tau": [1.0, 0.0, 0.0, -1.0]}, "observer.Q_tau")


def _write(tmp_path, doc: dict | str) -> str:
    p = tmp_path / "s.yaml"
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return str(p)


def test_key_in_the_wrong_node_section(tmp_path):
    path = _write(tmp_path, {"robot_sim": {"ros__parameters": {"patient": {"torque": [5.0, 0.0]}}}})
    with pytest.raises(ScenarioError) as exc:
        scenario.load(path)
    msg = str(exc.value)
    assert "patient.torque" in msg and "patient_emulator" in msg and "robot_sim" in msg
    text = open(path).read()
    with pytest.raises(ScenarioError, match="patient.torque"):
        scenario.parse_param_file(text)


def test_param_file_errors(tmp_path):
    with pytest.raises(ScenarioError, match="unknown parameter 'controller.gama'"):
        scenario.parse_param_file(yaml.safe_dump({"aan_controller": {"ros__parameters": {"controller": {"gama": 1}}}}))
    with pytest.raises(ScenarioError, match="ros__parameters"):
        scenario.parse_param_file(yaml.safe_dump({"aan_controller": {"controller": {"gamma": 1}}}))
    with pytest.raises(ScenarioError, match="not valid YAML"):
        scenario.parse_param_file("a: [1, 2")
    path = _write(tmp_path, "aan_controller:\n  ros__parameters:\n    controller: {gamma: .nan}\n")
    with pytest.raises(ScenarioError, match=re.escape("controller.gamma")):
        scenario.load(path)
    with pytest.raises(ScenarioError, match="does not exist"):
        scenario.load(str(tmp_path / "missing.yaml"))
    with pytest.raises(ScenarioError, match="no preset"):
        scenario.load("paper-9.9")


def test_param_file_sections_and_shared_values(tmp_path):
    doc = {"/**": {"ros__parameters": {"dt": 0.002, "trial_period": 4.0}},
           "/rehab/aan_controller": {"ros__parameters": {"controller": {"gamma": 0.2}}},
           "aan_controller": {"ros__parameters": {"interaction_factor": {"initial": 0.7}}}}
    sc = scenario.load(_write(tmp_path, doc))
    assert sc.dt == 0.002 and sc.steps_per_trial == 2000
    assert sc.controller.law_params.gamma == 0.2 and sc.controller.w_initial == 0.7
    assert sc["robot.m1"] == 1.0                      # default


def test_to_param_file_round_trips(tmp_path):
    sc = scenario.load("paper-3.2", {"controller.gamma": 0.05})
    again = scenario.load(_write(tmp_path, sc.to_param_file()))
    assert again.values == sc.values


@pytest.mark.parametrize("name", scenario.PRESETS)
def test_every_preset_loads_with_the_paper_setting(name):
    sc = scenario.load(name)
    assert sc.dt == 0.001 and sc.trial_period == 10.0 and sc.trials == 4 and sc["reset_each_trial"]
    assert sc.initial_state == ((3.0, 2.0), (1.0, 0.0))
    assert sc.reference.q == (1.0, 0.0) and sc.reference.kind == "constant"
    assert sc["controller.gamma"] == 0.01
    r = sc.robot
    assert (r.m1, r.m2, r.l1, r.l2, r.lc1, r.lc2, r.J1, r.J2, r.g) == (1.0, 0.5, 1.0, 0.6, 0.5, 0.3, 0.2083,
                                                                      0.054, 9.8)


def test_replace_validates():
    sc = scenario.load("paper-3.1a")
    assert sc.replace(controller__gamma=0.5).controller.law_params.gamma == 0.5
    with pytest.raises(ScenarioError, match="controller.gamma"):
        sc.replace(controller__gamma=-0.5)


def test_whole_nanosecond_dt_is_accepted():
    sc = scenario.load("paper-3.1a", {"dt": 6.5e-5, "trial_period": 0.65, "metrics.sample_period": 0.065})
    assert sc.steps_per_trial == 10000


def test_sub_nanosecond_dt_is_refused():
    _fails({"dt": 1.0000005e-3, "trial_period": 1.0000005, "metrics.sample_period": 1.0000005}, "dt", "nanoseconds")  # 1000000.5 ns


# --- reference -------------------------------------------------------------------------------------

def test_sine_reference_derivatives():
    ref = scenario.Reference("sine", (1.0, -0.5), (0.3, 0.2), 0.4)
    h = 1e-5
    for t in (0.0, 0.37, 2.2):
        q, dq, ddq = (np.array(v) for v in ref.at(t))
        qp, dqp, _ = (np.array(v) for v in ref.at(t + h))
        qm, dqm, _ = (np.array(v) for v in ref.at(t - h))
        np.testing.assert_allclose(dq, (qp - qm) / (2 * h), atol=1e-8)
        np.testing.assert_allclose(ddq, (dqp - dqm) / (2 * h), atol=1e-8)
    np.testing.assert_allclose(ref.at(0.0)[0], (1.0, -0.5))
    np.testing.assert_allclose(ref.at(2.5)[0], (1.0, -0.5), atol=1e-15)      # half period (f = 0.4 Hz)
    np.testing.assert_allclose(ref.at(0.625)[0], (1.3, -0.3))                # quarter period


# --- patient --------------------------------------------------------------------------------------

def _tri_mean(p, trial, T=10.0, sp=0.05):
    n = int(round(T / sp))
    return np.mean([patient.joint_torque(p, trial, k * sp, T)[0] for k in range(n + 1)])


@pytest.mark.parametrize("trial", range(4))
def test_triangle_profile_trial_mean(trial):
    """Sect. 3.2 with c = trial + 2: f = 0.5 c t + 0.5 rising to t = 5, then falling symmetrically.
    Over the 201 samples t = 0, 0.05, ..., 10: Σ f = 201·0.5 + 0.5 c · 0.05 · Σ min(n, 200 − n)
    = 100.5 + 250 c, so the mean is 0.5 + 250 c / 201 (the paper's reported means: 2.988, 4.231, 5.475, 6.719)."""
    p = patient.PatientParams(profile="triangle")
    c = trial + 2
    assert _tri_mean(p, trial) == pytest.approx(0.5 + 250 * c / 201, rel=1e-12)
    assert round(0.5 + 250 * c / 201, 3) == [2.988, 4.231, 5.475, 6.719][trial]


def test_triangle_profile_shape():
    p = patient.PatientParams(profile="triangle", triangle_direction=(1.0, -0.5))
    T = 10.0
    for trial in range(3):
        c = trial + 2
        assert patient.joint_torque(p, trial, 0.0, T) == pytest.approx((0.5, -0.25))
        assert patient.joint_torque(p, trial, 5.0, T)[0] == pytest.approx(2.5 * c + 0.5)
        assert patient.joint_torque(p, trial, 10.0, T)[0] == pytest.approx(0.5)
        for t in (0.7, 2.0, 4.1):            # symmetric about T/2, linear with slope 0.5 c
            assert patient.joint_torque(p, trial, t, T)[0] == pytest.approx(patient.joint_torque(p, trial, T - t, T)[0])
            assert patient.joint_torque(p, trial, t, T)[0] == pytest.approx(0.5 * c * t + 0.5)
    pf = patient.PatientParams(profile="triangle", triangle_growth="floor")
    assert patient.joint_torque(pf, 0, 5.0, T)[0] == pytest.approx(2.5 * 1 + 0.5)     # c = ⌊t/T⌋ + 1 = 1


def test_constant_and_none_profiles():
    assert patient.joint_torque(patient.PatientParams(), 3, 1.234, 10.0) == (10.0, 0.0)
    assert patient.joint_torque(patient.PatientParams(profile="none"), 0, 1.0, 10.0) == (0.0, 0.0)
    with pytest.raises(ValueError, match="patient.profile"):
        patient.PatientParams(profile="sine")


# --- the schema is the one source of defaults ------------------------------------------------------

def test_dataclass_defaults_are_the_schemas():
    sc = scenario.build("defaults", {})
    assert TwoLinkParams() == sc.robot
    assert scenario.ControllerParams() == sc.controller
    assert scenario.Reference() == sc.reference
    assert patient.PatientParams() == sc.patient
    assert ObserverParams() == sc.observer
    assert patient.GROWTH == P.BY_NAME["patient.triangle.growth"].choices


def test_structural_parameters_are_the_ones_that_shape_a_batch():
    """Exactly the parameters that set a batch's shape or code path (the list batch.py kept by hand
    before the schema flagged them): grids, trial counts, branches of the laws and profiles."""
    assert set(batch.STRUCTURAL) == {
        "dt", "trial_period", "trials", "reset_each_trial", "metrics.sample_period", "controller.law",
        "interaction_factor.source", "interaction_factor.torque_signal", "interaction_factor.motion_signal",
        "interaction_factor.joint", "minimal.exponent", "reference.kind", "patient.profile",
        "patient.triangle.growth", "joint_names", "controller.feedforward", "patient.adaptation.model"}


def test_the_experiments_schema_names_no_setting_of_a_deployment():
    """The core knows the experiment only: the graph's settings (graph.*, watchdog.*, trial_manager.*, the
    recorder's, the live view's) are the ROS side's (rehab_runtime.settings), refused here by name."""
    assert not [n for n in P.BY_NAME if n.split(".")[0] in ("graph", "watchdog", "trial_manager", "inputs")]
    with pytest.raises(ScenarioError, match="unknown parameter 'graph.mode'"):
        scenario.load("paper-3.1a", {"graph.mode": "realtime"})


def test_a_parameter_given_twice_is_refused_naming_it(tmp_path):
    twice = tmp_path / "twice.yaml"
    twice.write_text("/**:\n  ros__parameters:\n    trials: 2\n    trials: 3\n")
    with pytest.raises(ScenarioError, match=r"key 'trials' is given twice \(again on line 4\)"):
        scenario.load(twice)
    nested = tmp_path / "nested.yaml"
    nested.write_text("/**:\n  ros__parameters:\n    robot:\n      m1: 2.0\n    robot.m1: 3.0\n")
    with pytest.raises(ScenarioError, match=r"parameter 'robot.m1' is given twice in section '/\*\*'"):
        scenario.load(nested)
    # a node section may still override a shared value, as ROS does
    both = tmp_path / "both.yaml"
    both.write_text("/**:\n  ros__parameters:\n    trials: 2\naan_controller:\n  ros__parameters:\n"
                    "    controller.gamma: 0.02\n")
    assert scenario.load(both)["controller.gamma"] == 0.02


def test_a_runaway_scenario_is_refused_before_it_is_parsed(tmp_path):
    big = tmp_path / "big.yaml"
    big.write_text("/**:\n  ros__parameters:\n    initial.q: [" + ", ".join(["1.0"] * 300_000) + "]\n")
    with pytest.raises(ScenarioError, match=r"bytes is more than a scenario holds \(at most 1048576 bytes\)"):
        scenario.load(big)
    with pytest.raises(ScenarioError, match="initial.q: not valid YAML"):
        cli.parse_overrides(["initial.q=[1,"])


def test_a_changed_preset_is_not_compared_with_the_paper(tmp_path):
    """The paper's numbers are a preset's: a run with any experiment parameter changed says what
    changed and shows no paper column or 'reproduced' verdict (a deployment's settings do not count:
    tests/test_settings.py)."""
    assert scenario.load("paper-3.1a").changed_from_preset() == []
    sc = scenario.load("paper-3.1a", {"trials": 1, "trial_period": 1.0})
    assert sc.changed_from_preset() == ["trial_period", "trials"]
    text = report.table(offline.simulate(sc).to_json())
    assert "changed from the preset: trial_period, trials" in text and "reproduced" not in text
    assert "reproduced" in report.table(offline.simulate(scenario.load("paper-3.1a", {})).to_json())
    own = tmp_path / "mine.yaml"
    own.write_text("/**:\n  ros__parameters:\n    trials: 1\n    trial_period: 1.0\n")
    assert scenario.load(own).changed_from_preset() is None


@pytest.mark.parametrize("growth", ["trial_plus_one", "floor"])
def test_the_patients_peak_torque_is_the_largest_it_applies(growth):
    """peak_torque against the profile sampled at every tick of every trial (independent of its
    closed form), and a scenario whose patient exceeds the plant's plausibility bound is refused."""
    sc = scenario.load("paper-3.2", {"patient.triangle.growth": growth, "patient.triangle.direction": [0.5, -1.0],
                                     "dt": 0.01})
    g = sc.ticks
    sampled = max(max(abs(x) for x in patient.joint_torque(sc.patient, i, j * sc.dt, sc.trial_period))
                  for i in range(g.trials) for j in range(g.N + 1))
    assert patient.peak_torque(sc.patient, sc.trials, sc.trial_period) == pytest.approx(sampled, rel=1e-12)
    with pytest.raises(ScenarioError, match=r"'limits.patient_torque': 5.0 N·m is below the patient's own peak"):
        scenario.load("paper-3.2", {"limits.patient_torque": 5.0})
    with pytest.raises(ScenarioError, match=r"'limits.handle_force': 2000.0 N is below the patient's handle force, "
                                            r"2500 N"):
        scenario.load("paper-3.1a", {"patient.handle_force": [1500.0, -2000.0]})



def test_a_pickled_scenario_carries_its_schema_by_reference():
    """A batch ships scenarios to its workers: the schema goes as where it is defined, not whole."""
    import pickle
    sc = scenario.load("paper-3.1a", {"trials": 2})
    back = pickle.loads(pickle.dumps(sc))
    assert back == sc and back.schema is P.CORE and back.replace(trials=1)["trials"] == 1
    assert len(pickle.dumps(sc)) < 2 * len(pickle.dumps(dict(sc.values)))
