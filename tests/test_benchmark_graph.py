"""The AAN benchmark beyond one process: its chunks as Dask tasks (a LocalCluster, and a scheduler by its
address) merge to the in-process result bit for bit; one patient of a cohort run in the node graph, as a
lockstep session, equals its offline run and its row of the benchmark."""
from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from aan_core import benchmark, offline, scenario
from aan_core.cohort import load_cohort
from aan_core.metrics import EFFORT_KEYS
from rehab_runtime import settings
from rehab_bringup import session
from rehab_bringup.errors import VerdictError
from rehab_bringup.processes import fifo_priority_error

from helpers import assert_equal_to_offline

pytestmark = pytest.mark.system

CONTROLLERS = ["minimal", "error-based"]


def _same(a: dict, b: dict):
    assert a["classes"] == b["classes"]
    for c in CONTROLLERS:
        for k in benchmark.METRICS:
            assert np.array_equal(a[c][k], b[c][k], equal_nan=True), (c, k)


def _from_json(doc: dict) -> dict:
    """The per-patient arrays of ``./rehab benchmark --json`` (null: NaN), as :func:`benchmark.run` gives them."""
    out = {"classes": doc["classes"]}
    for c, m in doc["patients_metrics"].items():
        out[c] = {k: np.array([[np.nan if x is None else x for x in row] for row in v], dtype=float)
                  for k, v in m.items()}
    return out


def _wait_for(path: Path, proc, what: str, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, f"{what} exited with {proc.returncode}"
        assert time.monotonic() < deadline, f"{what} did not start within {timeout} s"
        time.sleep(0.1)             # polling a file another process writes, bounded by the deadline


ARGS = ["stroke", "--patients", "4", "--trials", "1", "--seed", "11", "--chunk", "3",     # chunks of 3 and 1
        "--controllers", ",".join(CONTROLLERS)]


def test_dask_tasks_merge_to_the_in_process_result_exactly(tmp_path):
    """The command's default (a LocalCluster it starts) and a cluster it did not start (a scheduler and a
    worker of Dask's own command line, reached by address) both equal the in-process run, bit for bit
    (the JSON keeps every float's repr). Each in a process of its own: Dask's processes stay children of
    the process that starts them."""
    here = benchmark.run(load_cohort("stroke"), {c: benchmark.CONTROLLERS[c] for c in CONTROLLERS}, 4, 1, seed=11, chunk=3, scheduler="none", stream=None)
    out = tmp_path / "local.json"
    run = subprocess.run([sys.executable, "-m", "aan_core.benchmark", *ARGS, "--workers", "2", "--json", str(out)],
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "scheduler local" in run.stderr and "benchmark [" in run.stderr          # the progress bar
    _same(here, _from_json(json.loads(out.read_text())))
    dask = [sys.executable, "-m", "distributed.cli.dask_scheduler"]
    sched_file = tmp_path / "scheduler.json"
    procs = [subprocess.Popen([*dask, "--scheduler-file", str(sched_file), "--port", "0", "--dashboard-address", ":0",
                               "--host", "127.0.0.1"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        _wait_for(sched_file, procs[0], "dask scheduler")
        address = json.loads(sched_file.read_text())["address"]
        procs.append(subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "1",
                                       "--nthreads", "1", "--dashboard-address", ":0", "--host", "127.0.0.1"],
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        out = tmp_path / "remote.json"
        run = subprocess.run([sys.executable, "-m", "aan_core.benchmark", *ARGS, "--scheduler", address,
                              "--json", str(out)], capture_output=True, text=True, timeout=300)
        assert run.returncode == 0, run.stderr
        _same(here, _from_json(json.loads(out.read_text())))
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(timeout=30)
    assert here["classes"] == [load_cohort("stroke").draw(11, i)[0] for i in range(4)]
    # no scheduler there: one line, exit 2
    run = subprocess.run([sys.executable, "-m", "aan_core.benchmark", *ARGS, "--scheduler", "tcp://127.0.0.1:9"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and run.stderr.strip().splitlines()[-1].startswith("error: Dask scheduler"), run.stderr
    assert "Traceback" not in run.stderr


def test_one_patient_of_a_cohort_in_the_graph_equals_its_offline_run_and_its_benchmark_row(ros_domain, tmp_path):
    stroke = load_cohort("stroke")
    index, ctl, trials = 5, "error-based", 2
    path = tmp_path / "patient.yaml"
    assert benchmark.main(["stroke", "--export", str(index), "--controllers", ctl, "--out", str(path),
                           "--trials", str(trials)]) == 0
    sc = scenario.load(str(path))
    assert sc.patient.strength > 0 and sc["controller.law"] == "error_based"       # a closed-loop patient
    res = session.run_session(str(path), domain_id=ros_domain, quiet=True, timeout=300, tmp_dir=str(tmp_path))
    assert_equal_to_offline(res, sc)
    want = offline.simulate(sc).to_json()["trials"]
    got = sorted(res["trials"], key=lambda t: t["index"])
    for g, w in zip(got, want):
        for k in EFFORT_KEYS:
            if w[k] is None:
                assert g[k] is None, k
            else:
                assert g[k] == pytest.approx(w[k], abs=1e-9), (g["index"], k)
    # the benchmark's own row for this patient (batch engine, the observer on for every law)
    row = benchmark.run_chunk(stroke, 0, benchmark.CONTROLLERS[ctl], index, index + 1, trials)
    for k in ("rms_error", "work_share", "patient_effort", "robot_work", "sparc", "participation"):
        np.testing.assert_allclose(row[k][0], [t[k] for t in got], rtol=0, atol=1e-9, err_msg=k)
    assert res["session_end"]["rejected"] == {}


#: the graph's SCHED_FIFO priority where an accuracy claim across processes is judged
GRAPH_PRIORITY = 40


@pytest.mark.alone
def test_a_closed_loop_patient_in_a_real_time_session_follows_its_offline_run(ros_domain, tmp_path):
    """The patient node's real-time path: the closed-loop terms on each state as it comes, by the phase
    since the trial manager's start, its adaptation at each trial's end. An accuracy claim across
    processes, so it is judged only where its precondition holds: the graph at SCHED_FIFO, and the
    session's real-time verdict (kept on) passed; otherwise the test says which did not hold and does
    not run. The clock's jitter is the difference from offline; the late-command stops are relaxed
    (the subject is the patient, not the deadline: the verdict judges those)."""
    if why := fifo_priority_error(GRAPH_PRIORITY):
        pytest.skip(f"accuracy across processes needs real-time priority: {why}")
    path = tmp_path / "patient.yaml"
    # proposed-torque reads the measured interaction (w_i from it), so the patient's side is measured too:
    # in real time the controller subscribes to a sensor only where its law needs one
    assert benchmark.main(["stroke", "--export", "5", "--controllers", "proposed-torque", "--out", str(path),
                           "--trials", "2"]) == 0
    over = {"dt": 2e-3, "metrics.sample_period": 0.01, "watchdog.command_timeout": 5.0, "watchdog.patient_timeout": 5.0,
            "watchdog.state_timeout": 5.0}
    try:
        res = session.run_session(str(path), mode="realtime", overrides=over, domain_id=ros_domain, quiet=True,
                                  timeout=120, tmp_dir=str(tmp_path), priority=GRAPH_PRIORITY)
    except VerdictError as e:       # said by the session, named: the machine did not give the loop its deadlines
        pytest.skip(f"precondition not met, accuracy not judged: {e}")
    want = offline.simulate(settings.load(str(path), over)).trials
    got = sorted(res["trials"], key=lambda t: t["index"])
    assert len(got) == 2
    for g, w in zip(got, want):
        assert g["rms_error"] == pytest.approx(w.rms_error, rel=0.15), (g["index"], g["rms_error"], w.rms_error)
        assert g["patient_effort"] == pytest.approx(w.patient_effort, rel=0.15), g["index"]
        assert g["work_share"] == pytest.approx(w.work_share, abs=0.1), g["index"]
        assert -3.0 < g["sparc"] < -1.0
    # the patient learnt between the trials as offline: its effort moves the same way
    assert np.sign(got[1]["patient_effort"] - got[0]["patient_effort"]) == \
        np.sign(want[1].patient_effort - want[0].patient_effort)
