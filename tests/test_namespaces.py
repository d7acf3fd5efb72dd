"""A graph's nodes under a namespace (``-r __ns:=/finger2``), configured by the same preset files:
the sections that reach them (rcl's matching), and a loud refusal of one that reaches none."""
from __future__ import annotations

import json
import os
import re
import shutil
import signal
import subprocess
import sys
import threading

import pytest
from mcap.reader import make_reader
from rcl_interfaces.srv import GetParameters
from rclpy.node import Node
from rclpy.parameter import Parameter

from aan_core import params as P
from aan_core import scenario
from rehab_bag.check import bag_counts
from rehab_bag.recorder import BagRecorderNode
from rehab_bringup import inprocess, session
from rehab_bringup.processes import executable
from rehab_runtime import runner

from helpers import assert_equal_to_offline, children_of, started, wait_gone, wait_until, way_down

PRESET_3_1B = str(scenario.resolve("paper-3.1b"))


@pytest.mark.unit
@pytest.mark.parametrize("section, node, reaches", [
    ("/**", "/aan_controller", True), ("/**", "/finger2/aan_controller", True),
    ("/**/aan_controller", "/aan_controller", True), ("/**/aan_controller", "/a/b/aan_controller", True),
    ("aan_controller", "/aan_controller", True), ("aan_controller", "/finger2/aan_controller", False),
    ("/finger2/aan_controller", "/finger2/aan_controller", True), ("/finger2/aan_controller", "/aan_controller", False),
    ("/*/aan_controller", "/finger2/aan_controller", True), ("/*/aan_controller", "/aan_controller", False),
    ("/**/aan_controller", "/finger2/robot_sim", False), ("aan_control", "/aan_controller", False),
])
def test_a_section_reaches_the_nodes_rcl_would_apply_it_to(section, node, reaches):
    assert bool(scenario.section_pattern(section).match(node)) is reaches
    assert scenario.sections_reaching_no_node([section], [node]) == ([] if reaches else [section])


@pytest.mark.system
def test_a_namespaced_node_takes_the_presets_values(ros, tmp_path):
    """paper-3.1b's controller section (``/**/aan_controller``) reaches ``/finger2/aan_controller``: it
    holds w1 = 0.6, not the default 0.4 (read over its parameter service by a client of the test)."""
    p = subprocess.Popen([executable("aan_controller", "aan_controller"), "--ros-args", "-r", "__ns:=/finger2",
                          "--params-file", PRESET_3_1B, "-p", "graph.autostart:=false"],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        client = ros.node("parameter_reader").create_client(GetParameters, "/finger2/aan_controller/get_parameters")
        wait_until(lambda: client.service_is_ready() or p.poll() is not None, 30.0, ros.spin, "its parameter service")
        assert p.poll() is None, p.stdout.read()
        future = client.call_async(GetParameters.Request(names=["interaction_factor.initial", "trials"]))
        wait_until(future.done, 10.0, ros.spin, "the answer")
        w, trials = [v.double_value if v.type == 3 else v.integer_value for v in future.result().values]
        assert (w, trials) == (0.6, 4)
    finally:
        p.terminate()
        p.wait(timeout=30)


@pytest.mark.system
def test_a_section_that_reaches_no_node_is_refused_naming_it(ros_domain, tmp_path):
    """A section for the node under the root namespace, given to it under /finger2: the executable
    exits 2 at start-up with one line naming the section and the node as it runs; ./rehab session
    refuses a scenario with a section that reaches none of its graph's nodes, before starting any."""
    bad = tmp_path / "bad.yaml"
    bad.write_text("/**:\n  ros__parameters: {trials: 2}\naan_controller:\n  ros__parameters:\n"
                   "    interaction_factor: {initial: 0.6}\n")
    p = subprocess.run([executable("aan_controller", "aan_controller"), "--ros-args", "-r", "__ns:=/finger2",
                        "--params-file", str(bad), "-p", "graph.autostart:=false"], capture_output=True, text=True,
                       timeout=60)
    out = p.stdout + p.stderr
    errors = [line for line in out.splitlines() if line.startswith("error:")]
    assert p.returncode == 2 and "Traceback" not in out, out[-2000:]
    assert len(errors) == 1 and "section 'aan_controller' reaches no node here (/finger2/aan_controller)" in errors[0]
    stray = tmp_path / "stray.yaml"
    stray.write_text(bad.read_text().replace("aan_controller:", "/finger2/aan_controller:"))
    with pytest.raises(session.SessionError, match=r"section '/finger2/aan_controller' reaches no node of the graph"):
        session.run_session(str(stray), domain_id=ros_domain, quiet=True, timeout=60, tmp_dir=str(tmp_path))
    assert list(tmp_path.glob("rehab-session-*")) == []         # refused before anything started


@pytest.mark.ros
def test_two_namespaced_graphs_on_one_domain_run_their_own_experiments_on_their_own_clocks(ros, tmp_path):
    """/finger1 on paper-3.1a and /finger2 on paper-3.1b, lockstep, in one process on one domain: each
    controller summarises its own experiment, equal to its offline run to 1e-9; a use_sim_time node of
    /finger1 (its /clock remapped to the robot's) sees that robot's time only: it never goes back,
    while the other robot's clock runs too; a recorder in /finger1 records /finger1's topics only."""
    bag = tmp_path / "finger1.mcap"
    recorder = ros.add(BagRecorderNode(context=ros.context, namespace="/finger1", parameter_overrides=[
        Parameter("output", value=str(bag)), Parameter("discovery_period", value=0.05)]))

    short = {"trial_period": 0.5, "trials": 2}
    graphs = {ns: (sc := scenario.load(name, short), inprocess.build_graph(sc, context=ros.context, namespace=ns))
              for ns, name in (("/finger1", "paper-3.1a"), ("/finger2", "paper-3.1b"))}
    probe = ros.add(Node("time_probe", namespace="/finger1", context=ros.context,
                         parameter_overrides=[Parameter("use_sim_time", value=True)],
                         cli_args=["--ros-args", "-r", "/clock:=/finger1/clock"]))
    seen = []
    probe.create_timer(0.001, lambda: seen.append(probe.get_clock().now().nanoseconds), clock=None)
    nodes = [n for _, g in graphs.values() for n in g.values()]
    for n in nodes:
        ros.add(n)
    assert runner.spin_until_done(ros.executor, nodes, ros.context, deadline_s=120.0) == 0
    for ns, (sc, g) in graphs.items():
        assert_equal_to_offline(inprocess.summary(sc, g, "lockstep"), sc)
        assert g[P.CONTROLLER].get_fully_qualified_name() == f"{ns}/aan_controller"
    recorder.close()
    recorded = bag_counts(str(bag))
    assert recorded.get("/finger1/joint_states", 0) > 0 and recorded.get("/finger1/clock", 0) > 0, recorded
    assert all(t.startswith("/finger1/") for t in recorded), sorted(recorded)
    stamps = [t for t in seen if t > 0]
    assert stamps, "the probe never got the robot's time"
    assert all(b >= a for a, b in zip(stamps, stamps[1:])), "the probe's time went back"


@pytest.mark.unit
@pytest.mark.parametrize("specs, error", [
    (["finger1"], "give NAME=SCENARIO"), (["finger1="], "give NAME=SCENARIO"),
    (["1finger=paper-3.1a"], "not a namespace name"), (["fin/ger=paper-3.1a"], "not a namespace name"),
    (["a=paper-3.1a", "a=paper-3.1b"], "robot 'a' is given twice"),
])
def test_robots_are_named_once_each_as_namespaces(specs, error):
    with pytest.raises(session.SessionError, match=error):
        session.parse_robots(specs)
    assert session.parse_robots(["finger1=paper-3.1a", "finger_2=x.yaml"]) == [("finger1", "paper-3.1a"),
                                                                              ("finger_2", "x.yaml")]


@pytest.mark.system
def test_a_session_of_two_robots_runs_each_ones_experiment_into_one_bag(ros_domain, tmp_path):
    """``./rehab session --robot finger1=paper-3.1a --robot finger2=paper-3.1b``: a line per trial per
    robot, each robot's summary equal to its own offline run (1e-9), one bag in which each robot's
    part holds only its own topics, exactly what its nodes sent, and its own scenario (read with the
    mcap library itself); ``bag report`` reports both robots, each equal to offline."""
    out, bag = tmp_path / "two.json", tmp_path / "two.mcap"
    p = subprocess.run([sys.executable, "-m", "rehab_bringup.session", "--robot", "finger1=paper-3.1a",
                        "--robot", "finger2=paper-3.1b", "--set", "trials=2", "--set", "trial_period=2.0",
                        "--layout", "sides",
                        "--bag", str(bag), "--json", str(out)], capture_output=True, text=True, timeout=600)
    assert p.returncode == 0 and "Traceback" not in p.stderr, p.stdout[-3000:] + p.stderr[-3000:]
    lines = [ln.split(" w = ")[0] for ln in p.stdout.splitlines() if ": trial " in ln]
    assert sorted(lines) == sorted(f"{r}: trial {i}/2:" for r in ("finger1", "finger2") for i in (1, 2))
    res = json.loads(out.read_text())
    assert res["errors"] == {} and set(res["robots"]) == {"finger1", "finger2"}
    for robot, ref in (("finger1", "paper-3.1a"), ("finger2", "paper-3.1b")):
        r = res["robots"][robot]
        assert r["namespace"] == f"/{robot}" and r["scenario"] == ref
        for key in ("other_namespaces", "impostors", "unheard_subscribers", "service_clients"):
            assert r[key] == {}, (key, r[key])          # the other robot, the shared recorder: no strangers
        assert_equal_to_offline(r, scenario.load(ref, {"trials": 2, "trial_period": 2.0}))
        assert res["bag_check"][robot]["ok"] and res["bag_check"][robot]["differences"] == {}
    # the bag, read with the mcap library alone: every graph topic under one robot, each robot's record
    with open(bag, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
        records = {m.name: m.metadata for m in reader.iter_metadata()}
    graph = [t for t in counts if t.rsplit("/", 1)[-1] in ("joint_states", "torque_command", "trial_summary")]
    assert sorted(graph) == sorted(f"/{r}/{t}" for r in ("finger1", "finger2")
                                   for t in ("joint_states", "torque_command", "trial_summary"))
    ticks = scenario.load("paper-3.1a", {"trials": 2, "trial_period": 2.0}).total_ticks
    assert counts["/finger1/joint_states"] == counts["/finger2/joint_states"] == ticks    # a state per tick
    assert records["rehab_scenario/finger1"]["scenario_name"] == "paper-3.1a"
    assert records["rehab_scenario/finger2"]["scenario_name"] == "paper-3.1b"
    rep = subprocess.run([sys.executable, "-m", "rehab_bag.bagtool", "report", str(bag), "--no-plots",
                          "--json", str(tmp_path / "report.json"), "--out", str(tmp_path / "report")],
                         capture_output=True, text=True, timeout=300)
    assert rep.returncode == 0, rep.stdout[-2000:] + rep.stderr[-2000:]
    reports = json.loads((tmp_path / "report.json").read_text())["robots"]
    for robot, ref in (("finger1", "paper-3.1a"), ("finger2", "paper-3.1b")):
        assert reports[f"/{robot}"]["check"]["ok"] is True and reports[f"/{robot}"]["scenario"] == ref
        assert_equal_to_offline(reports[f"/{robot}"], scenario.load(ref, {"trials": 2, "trial_period": 2.0}))
        assert (tmp_path / "report" / robot / "summary.json").exists()


@pytest.mark.system
def test_ctrl_c_of_a_session_of_two_robots_takes_each_graph_down_the_safe_way(tmp_path):
    """Ctrl-C of a two-robot session mid-trial: one line naming the signal, no traceback; each robot's
    graph is deactivated in reverse order (its plant first, holding its robot), as the one bag
    shows, and no process of the session is left running."""
    bag = tmp_path / "stopped.mcap"
    env = {k: v for k, v in os.environ.items() if k != "ROS_DOMAIN_ID"}
    p = subprocess.Popen([sys.executable, "-u", "-m", "rehab_bringup.session", "--robot", "finger1=paper-3.1a",
                          "--robot", "finger2=paper-3.1b", "--bag", str(bag), "--set", "trial_period=1.0",
                          "--json", str(tmp_path / "stopped.json")],
                         env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines: list = []
    reader = threading.Thread(target=lambda: lines.extend(iter(p.stdout.readline, "")), daemon=True)
    reader.start()
    try:
        # both graphs running (a busy machine brings one up seconds after the other: stopped in its bring-up,
        # it has no way down to show)
        wait_until(lambda: p.poll() is not None or all(any(x.startswith(f"{r}: trial 1/") for x in lines)
                                                        for r in ("finger1", "finger2")), 120, what="each robot's first trial's end")
        assert p.poll() is None, "".join(lines)[-2000:]
        kids = {k: started(k) for k in children_of(p.pid)}
        p.send_signal(signal.SIGINT)
        p.wait(timeout=60)
        reader.join(timeout=10)
        out = "".join(lines)
        errors = [x for x in lines if x.startswith("error:")]
        assert p.returncode == 1 and "Traceback" not in out and "warning" not in out, out[-3000:]
        assert len(errors) == 1 and "stopped by SIGINT" in errors[0], out[-3000:]
        wait_gone(kids, 20, "the graphs to stop")
        shutil.rmtree(re.search(r"logs in (/\S+?)\)", out).group(1), ignore_errors=True)
    finally:
        if p.poll() is None:
            p.kill()
    # every robot's own way down is in the JSON: the session waited for each robot's thread to end (a
    # Thread.join that the signal interrupts can report a live thread ended: the bag then lost a robot's end)
    res = json.loads((tmp_path / "stopped.json").read_text())
    assert set(res["errors"]) == {"finger1", "finger2"}, res["errors"]
    deactivated, stops = way_down(bag)
    for robot in ("finger1", "finger2"):
        assert deactivated.get(f"/{robot}") == ["robot_sim", "aan_controller", "patient_emulator",
                                                "force_observer"], deactivated
        assert stops[f"/{robot}/robot_sim"] == "the plant was deactivated (lifecycle)", stops
