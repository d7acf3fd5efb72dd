"""A recorded interaction torque replayed as the patient's profile gives back the original run."""
from __future__ import annotations

import csv
import io

import numpy as np
import pytest

from aan_core import batch, offline, patient, replay, scenario

SHORT = {"trial_period": 1.0, "trials": 3}


def _write_csv(path, sc, header=("time_s", "tau1", "tau2")):
    """The Sect. 3.2 triangle at every tick stamp n dt, as a recording would hold it."""
    N, dt, T = sc.steps_per_trial, sc.dt, sc.trial_period
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i in range(sc.trials):
            for j in range(N + 1):
                n = i * (N + 1) + j
                tau = patient.joint_torque(sc.patient, i, j * dt, T)
                if header[0] == "time_s":
                    w.writerow([repr(n * dt), repr(tau[0]), repr(tau[1])])
                else:
                    ns = n * round(dt * 1e9)
                    w.writerow([ns // 10**9, ns % 10**9, repr(tau[0]), repr(tau[1])])


@pytest.mark.parametrize("header", [("time_s", "tau1", "tau2"),
                                    ("header.stamp.sec", "header.stamp.nanosec", "effort[0]", "effort[1]")])
def test_replaying_the_triangle_reproduces_the_triangle_run(tmp_path, header, run):
    orig = scenario.load("paper-3.2", SHORT)
    path = tmp_path / "tau.csv"
    _write_csv(path, orig, header)
    rep = scenario.load("paper-3.2", SHORT | {"patient.profile": "replay", "patient.replay.file": str(path)})
    a, b = run("paper-3.2", SHORT), offline.simulate(rep)
    for ta, tb in zip(a.trials, b.trials):
        assert ta.tracking_error == tb.tracking_error
        assert ta.mean_interaction_torque == tb.mean_interaction_torque
        assert ta.w == tb.w


def test_sample_and_hold_and_zero_outside_the_span():
    rec = replay._check([1000, 2000, 4000], [(1.0, 0.0), (2.0, -1.0), (3.0, 0.5)], "t")
    assert rec.at(999) == (0.0, 0.0)
    assert rec.at(1000) == (1.0, 0.0) and rec.at(1999) == (1.0, 0.0)
    assert rec.at(3999) == (2.0, -1.0) and rec.at(4000) == (3.0, 0.5)
    assert rec.at(4001) == (0.0, 0.0)


def test_bad_replay_sources_are_refused_naming_the_key(tmp_path):
    with pytest.raises(scenario.ScenarioError, match="patient.replay.file.*needs"):
        scenario.load("paper-3.1a", {"patient.profile": "replay"})
    with pytest.raises(scenario.ScenarioError, match="patient.replay.file.*cannot read"):
        scenario.load("paper-3.1a", {"patient.profile": "replay", "patient.replay.file": str(tmp_path / "no.csv")})
    bad = tmp_path / "nan.csv"
    bad.write_text("time_s,tau1,tau2\n0.0,1.0,0.0\n0.001,nan,0.0\n")
    with pytest.raises(scenario.ScenarioError, match="non-finite"):
        scenario.load("paper-3.1a", {"patient.profile": "replay", "patient.replay.file": str(bad)})
    cols = tmp_path / "cols.csv"
    cols.write_text("when,tau1,tau2\n0.0,1.0,0.0\n")
    with pytest.raises(scenario.ScenarioError, match="no time column"):
        scenario.load("paper-3.1a", {"patient.profile": "replay", "patient.replay.file": str(cols)})


def test_sweep_runs_replay_scenarios_one_by_one(tmp_path, run):
    orig = scenario.load("paper-3.2", SHORT)
    path = tmp_path / "tau.csv"
    _write_csv(path, orig)
    rep = scenario.load("paper-3.2", SHORT | {"patient.profile": "replay", "patient.replay.file": str(path)})
    with pytest.raises(ValueError, match="not vectorised"):
        batch.simulate_batch([rep, rep])
    out = batch.sweep([rep, rep], stream=io.StringIO())
    assert [t.tracking_error for t in out[0].trials] == [t.tracking_error for t in run("paper-3.2", SHORT).trials]
    assert np.isfinite(out[1].trials[-1].cost)


def test_match_topic_absolute_relative_namespaced_and_ambiguous():
    rec = ["/patient/joint_torque", "/f1/patient/joint_torque", "/f2/patient/joint_torque", "/joint_states"]
    assert replay.match_topic(rec, "/f1/patient/joint_torque") == "/f1/patient/joint_torque"
    assert replay.match_topic(rec, "patient/joint_torque") == "/patient/joint_torque"       # the root one first
    assert replay.match_topic(rec, "patient/joint_torque", namespace="/f2") == "/f2/patient/joint_torque"
    assert replay.match_topic(rec[1:], "patient/joint_torque", namespace="/f3") is None
    with pytest.raises(ValueError, match="several namespaces"):
        replay.match_topic(rec[1:], "patient/joint_torque")
    assert replay.match_topic(rec, "/joint_torque") is None
