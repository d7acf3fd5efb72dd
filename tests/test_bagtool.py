"""``python -m rehab_bag.bagtool`` (./rehab bag) on bags written by BagWriter with known contents (no DDS)."""
from __future__ import annotations

import csv
import json
import math
import re
import subprocess
import sys
from pathlib import Path

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import Writer
from rosgraph_msgs.msg import Clock
from std_msgs.msg import String

from aan_core import offline
from aan_core import scenario as S
from rehab_bag import bagtool, check, mcap_bag, recorder
from rehab_bag.mcap_bag import BagWriter
from rehab_runtime import msgs, topics, typed
from rehab_runtime import settings as graph_settings

from helpers import cdr, legacy_stiffness, legacy_status, read_mcap, read_rosbags, type_name

pytestmark = pytest.mark.unit

T0 = 1_700_000_000_000_000_000      # ns: log times of the synthetic bags start here


@pytest.fixture(scope="module")
def run():
    """A short compensated-law run (it uses the observer, so every topic matters), every tick traced."""
    sc = graph_settings.load("paper-3.3", {"dt": 0.01, "trial_period": 0.5, "trials": 2, "graph.mode": "lockstep"})
    return sc, offline.simulate(sc, traces=True, trace_stride=1)


def session_bag(path, sc, res, summaries=None, namespace="", drop=(), upto=None, extra=None, form="typed",
                safety=(), stamp_shift=None, periods=None):
    """The bag a lockstep session of ``sc`` records, built from the offline run ``res`` (which the
    graph reproduces tick for tick): states, τ_i, τ̂_i, K per tick, a summary per trial, events, and
    the ``safety`` events (``(kind, node, tick, fields)``); the graph's messages in ``form``: ``typed``
    (rehab_interfaces, written with rehab_runtime.typed) or ``legacy`` (as the graph published them
    before: helpers.legacy_*); without the ``(relative topic, tick)`` messages in ``drop`` (lost on
    the way); ``upto``: the session stopped (Ctrl-C) before tick ``upto``, no session_end;
    ``stamp_shift``: ``{tick: ns}`` added to that tick's K stamp; ``extra(writer)`` adds records first;
    ``periods``: ``{trial: s}`` the summaries say their trial ran (default T)."""
    tr, N = res.traces, sc.steps_per_trial
    ticks = sc.ticks
    names = tuple(sc["joint_names"])
    summaries = summaries if summaries is not None else [t.to_json() for t in res.trials]
    ns = namespace.rstrip("/")
    law = sc["controller.law"]
    counters = {"rejected": {}, "saturated_steps": res.saturated_steps}
    k = 0
    with BagWriter(path) as w:
        w.add_metadata(mcap_bag.SCENARIO_RECORD, recorder.scenario_record(sc.name, dict(sc.values)))

        def put(rel, m, qos=topics.GRAPH_QOS):
            nonlocal k
            if (rel, n) in drop:
                return
            topic = rel if rel.startswith("/") else f"{ns}/{rel}"
            if not w.has_topic(topic):
                w.add_topic(topic, type_name(m), offered_qos_profiles=[qos])
            w.write(topic, cdr(m), T0 + 1000 * k)
            k += 1

        if extra is not None:
            extra(w)
        for n in range(len(tr["t"]) if upto is None else upto):
            i, j = ticks.trial_phase(n)
            st = msgs.stamp_of(ticks.ns(n))
            put(topics.CLOCK, Clock(clock=st), topics.CLOCK_QOS)
            if j == 0:
                put(topics.TRIAL_EVENT, typed.event_msg("start", ticks.ns(n), trial=i + 1, tick=n) if form == "typed"
                    else legacy_status("trial_event", "start", {"trial": i + 1, "tick": n}))
            put(topics.JOINT_STATES, msgs.joint_state(st, names, tr["q"][n], tr["dq"][n], (0.0, 0.0)))
            put(topics.ESTIMATE, msgs.joint_state(st, names, effort=tr["tau_hat"][n]))
            shift = (stamp_shift or {}).get(n, 0)
            put(topics.STIFFNESS, typed.stiffness_msg(tr["K"][n], msgs.stamp_of(ticks.ns(n) + shift))
                if form == "typed" else legacy_stiffness(tr["K"][n]))
            put(topics.INTERACTION, msgs.joint_state(st, names, effort=tr["tau_i"][n]))
            for kind, node, at, fields in safety:
                if at == n:
                    put(topics.SAFETY_EVENT, typed.safety_msg(kind, node, ticks.ns(n), **fields) if form == "typed"
                        else legacy_status("safety_event", kind, _legacy_safety(kind, fields) | {
                            "node": node, "stamp_ns": ticks.ns(n)}))
            if j == N:
                s = summaries[i]
                put(topics.TRIAL_SUMMARY, typed.summary_msg(s, stamp=st, law=law,
                                                            period=(periods or {}).get(i + 1, sc.trial_period))
                    if form == "typed" else legacy_status("trial_summary", f"trial {i + 1}", {
                        "index": s["index"], "w": s["w"], "json": json.dumps(s)}))
        if upto is None:
            put(topics.TRIAL_EVENT, typed.event_msg("session_end", ticks.ns(n), tick=n, counters=counters)
                if form == "typed" else legacy_status("trial_event", "session_end", counters | {"tick": n}))
    return path


def _legacy_safety(kind: str, fields: dict) -> dict:
    """A safety event's values as the old nodes sent them: lists, ``after_s``, a reset's reason as ``released``."""
    rename = {"after": "after_s"} | ({"reason": "released"} if kind == "reset" else {})
    return {rename.get(k, k): list(v) if isinstance(v, tuple) else v for k, v in fields.items()}


def bag(*argv, capsys):
    code = bagtool.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_recorded_scenario_reads_back_as_the_scenario(tmp_path):
    """The recorder's ``rehab_scenario`` record, written into a bag, is read back by the bag tools
    as the very scenario (every resolved value), overrides included; one that does not validate is
    stored as given, with the reason."""
    sc = graph_settings.load("paper-3.2", {"controller.gamma": 0.02, "initial.q": [2.5, 1.0], "trials": 3})
    path = tmp_path / "scenario.mcap"
    with BagWriter(path) as w:
        w.add_metadata(mcap_bag.SCENARIO_RECORD, recorder.scenario_record(sc.name, dict(sc.values)))
    back = bagtool.Bag(path).scenario()
    assert back.name == "paper-3.2" and back.values == sc.values
    bad = recorder.scenario_record("x", {"interaction_factor.initial": 1.5})
    assert "interaction_factor.initial" in bad["error"] and "1.5" in bad["parameters_yaml"]


def test_report_equals_the_summaries_put_in(tmp_path, run, capsys):
    sc, res = run
    path = session_bag(tmp_path / "session.mcap", sc, res)
    out = tmp_path / "rep"
    code, text, err = bag("report", path, "--out", out, "--json", tmp_path / "s.json", capsys=capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert json.loads((tmp_path / "s.json").read_text()) == summary
    want = json.loads(json.dumps(res.to_json("lockstep")))      # ./rehab offline --json, mode as a session's
    assert {k: summary[k] for k in want} == want                  # same keys and values, trials included
    c = summary["check"]
    assert c["ok"] is True and not c["missing"] and len(c["trials"]) == 2
    assert set(c["max_abs_diff"]) == set(bagtool.CHECK_KEYS) and max(c["max_abs_diff"].values()) <= 1e-9
    assert max(c["max_abs_diff"].values()) == 0.0      # the same float operations as the controller's
    assert summary["session_end"] == {"rejected": {}, "saturated_steps": res.saturated_steps,
                                      "tick": len(res.traces["t"]) - 1}     # the counters put in, and its tick
    assert summary["safety_events"] == []
    pngs = sorted(p.name for p in out.glob("*.png"))
    assert pngs == sorted(f"paper-3.3_{n}.png" for n in ("tracking_error", "joint_angles", "stiffness",
                                                         "interaction_torque"))
    assert all((out / p).stat().st_size > 5000 for p in pngs)
    assert "agrees" in text and "trial" in text


def test_report_says_what_departed_from_the_scenario_while_it_ran(tmp_path, run, capsys):
    """A therapist's γ from trial 2 (the controller's parameter_changes counters on /diagnostics) and
    trial 1 run 0.25 s (its summary's period): the report's JSON and table name both, as the session's
    JSON does; with neither, nothing is said."""
    sc, res = run

    def diagnostics(w):
        arr = DiagnosticArray(status=[msgs.status("/aan_controller", "session complete",
                                                  {"parameter_changes": {"2": {"controller.gamma": 0.5}}})])
        w.add_topic("/diagnostics", type_name(arr), offered_qos_profiles=[topics.GRAPH_QOS])
        w.write("/diagnostics", cdr(arr), T0)
    path = session_bag(tmp_path / "departed.mcap", sc, res, extra=diagnostics, periods={1: 0.25})
    code, text, err = bag("report", path, "--out", tmp_path / "rep", "--no-plots", capsys=capsys)
    assert code == 0, err
    summary = json.loads((tmp_path / "rep" / "summary.json").read_text())
    assert summary["changed_between_trials"] == {"2": {"controller.gamma": 0.5}}
    assert summary["trial_periods_s"] == {"1": 0.25}
    assert "changed between trials: from trial 2: controller.gamma = 0.5" in text, text
    assert "trials that ran other than T: trial 1: 0.25 s" in text, text
    plain = session_bag(tmp_path / "plain.mcap", sc, res)
    code, text, err = bag("report", plain, "--out", tmp_path / "rep2", "--no-plots", capsys=capsys)
    summary = json.loads((tmp_path / "rep2" / "summary.json").read_text())
    assert summary["changed_between_trials"] == {} and summary["trial_periods_s"] == {}
    assert "changed between trials" not in text and "other than T" not in text


#: a protective stop, its standstill and its reset, as a plant reports them (rad, rad/s, s)
SAFETY = (("protective_stop", "/robot_sim", 7, {"reason": "e-stop", "pose": (0.5, -0.25), "q": (0.5, -0.25),
                                                "dq": (0.125, -2.0)}),
          ("standstill", "/robot_sim", 9, {"q": (0.5, -0.2), "after": 0.02}),
          ("reset", "/robot_sim", 30, {"reason": "e-stop"}))


@pytest.mark.parametrize("stopped", [False, True], ids=["whole", "stopped in trial 2"])
def test_a_bag_from_before_the_typed_messages_gives_the_same_report(tmp_path, run, capsys, stopped):
    """The same session recorded the old way (DiagnosticStatus summaries with a ``json`` value and events,
    K(t) as Float64MultiArray) and the new way (rehab_interfaces): ``bag report`` gives the same JSON
    (trials, session_end, safety events, the cross-check), the summaries put in; ``bag info`` the same
    trials, and names the legacy topics."""
    sc, res = run
    upto = sc.steps_per_trial + 1 + sc.steps_per_trial // 2 if stopped else None
    got = {}
    for form in ("typed", "legacy"):
        path = session_bag(tmp_path / f"{form}.mcap", sc, res, form=form, safety=SAFETY, upto=upto)
        code, text, err = bag("report", path, "--out", tmp_path / form, "--no-plots", "--json", "-", capsys=capsys)
        assert code == 0 and ("note: /safety_event, /stiffness, /trial_event, /trial_summary: recorded before the "
                              "typed messages" in err) == (form == "legacy"), err
        assert "safety event: protective_stop said by /robot_sim (e-stop)\nsafety event: standstill said by " \
               "/robot_sim\nsafety event: reset said by /robot_sim (e-stop)\n" in err
        got[form] = json.loads(text)
        assert got[form].pop("bag") == str(path)
        code, text, _ = bag("info", path, "--json", capsys=capsys)
        info = json.loads(text)
        assert info["trials"] == got[form]["trials"]
        assert info["legacy_topics"] == ([] if form == "typed" else ["/safety_event", "/stiffness", "/trial_event",
                                                                      "/trial_summary"])
    assert got["typed"] == got["legacy"]
    r = got["typed"]
    assert r["trials"] == [t.to_json() for t in res.trials][:1 if stopped else 2]
    assert r["check"]["ok"] is True and max(r["check"]["max_abs_diff"].values()) == 0.0
    assert r["safety_events"] == [
        {"kind": "protective_stop", "node": "/robot_sim", "stamp_ns": sc.ticks.ns(7), "reason": "e-stop",
         "pose": [0.5, -0.25], "q": [0.5, -0.25], "dq": [0.125, -2.0]},
        {"kind": "standstill", "node": "/robot_sim", "stamp_ns": sc.ticks.ns(9), "q": [0.5, -0.2], "after_s": 0.02},
        {"kind": "reset", "node": "/robot_sim", "stamp_ns": sc.ticks.ns(30), "reason": "e-stop"}]
    assert ("session_end" in r) != stopped


def test_report_names_what_a_lossy_bag_is_missing_and_checks_the_rest(tmp_path, run, capsys):
    """States and torques lost on the way: the report names each gap by trial, recomputes and
    compares only what the recorded topics still determine, and still agrees on that."""
    sc, res = run
    N, stride = sc.steps_per_trial, sc.sample_stride
    lost = {(topics.JOINT_STATES, sc.ticks.tick_at(0, N)),                  # trial 1's final state
            (topics.INTERACTION, sc.ticks.tick_at(1, 0)), (topics.INTERACTION, sc.ticks.tick_at(1, 2 * stride)),
            (topics.STIFFNESS, sc.ticks.tick_at(0, stride))}                # one of trial 1's K samples
    path = session_bag(tmp_path / "lossy.mcap", sc, res, drop=lost)
    code, text, _ = bag("report", path, "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    assert code == 0
    c = json.loads((tmp_path / "r" / "summary.json").read_text())["check"]
    assert "trial 2: 2 interaction_torque samples" in c["missing"]
    assert f"trial 1: joint_states of tick {N}, 1 stiffness samples, stiffness of some ticks" in c["missing"]
    assert not any("matched to ticks by order" in m for m in c["missing"])     # K is matched by its stamp
    first, second = c["trials"]
    assert "tracking_error" not in first and "cost" not in first and "mean_interaction_torque" in first
    assert "mean_stiffness" not in first
    assert "mean_interaction_torque" not in second and "tracking_error" in second
    assert second["mean_stiffness"] == 0.0 and second["cost_c"] == 0.0     # trial 2's K(t) is not shifted
    assert c["ok"] is True and "incomplete: trial 1: joint_states" in text


def test_a_legacy_bag_matches_k_to_ticks_by_order_and_says_a_lost_one_shifts_it(tmp_path, run, capsys):
    """K(t) without a stamp (a bag from before StiffnessStamped): matched to ticks by order, as before;
    one lost shifts every later K by a tick, which the report says, and the cross-check then disagrees."""
    sc, res = run
    path = session_bag(tmp_path / "old.mcap", sc, res, form="legacy",
                       drop={(topics.STIFFNESS, sc.ticks.tick_at(0, sc.sample_stride))})
    code, text, _ = bag("report", path, "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    c = json.loads((tmp_path / "r" / "summary.json").read_text())["check"]
    ticks = len(res.traces["t"])
    assert f"{ticks - 1} stiffness messages for {ticks} joint states: K is matched to ticks by order (a bag from " \
           f"before K was stamped), so it may be shifted" in c["missing"]
    assert code == 3 and c["ok"] is False and c["trials"][0]["mean_stiffness"] > 0.0    # trial 1's K shifted
    assert "trial 2: 1 stiffness samples, stiffness of some ticks" in c["missing"]       # its last K is gone


def test_report_flags_a_summary_the_raw_topics_contradict(tmp_path, run, capsys):
    sc, res = run
    bad = [t.to_json() for t in res.trials]
    bad[1]["tracking_error"] = [bad[1]["tracking_error"][0] + 1e-3, bad[1]["tracking_error"][1]]
    path = session_bag(tmp_path / "bad.mcap", sc, res, summaries=bad, namespace="/robot1")
    code, text, _ = bag("report", path, "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    assert code == 3 and "DISAGREES" in text and summary["check"]["ok"] is False
    assert summary["trials"] == bad                                  # the summary is reported as recorded
    assert summary["check"]["trials"][1]["tracking_error"] == pytest.approx(1e-3, rel=1e-6)
    assert summary["check"]["trials"][0]["tracking_error"] == 0.0
    assert not list((tmp_path / "r").glob("*.png"))


def test_info(tmp_path, run, capsys):
    sc, res = run
    path = session_bag(tmp_path / "info.mcap", sc, res)
    code, text, _ = bag("info", path, "--json", capsys=capsys)
    d = json.loads(text)
    ticks = len(res.traces["t"])
    counts = {t["topic"]: t["count"] for t in d["topics"]}
    assert counts == {"/clock": ticks, "/joint_states": ticks, "/interaction_torque_estimate": ticks,
                      "/stiffness": ticks, "/interaction_torque": ticks, "/trial_summary": 2, "/trial_event": 3}
    assert d["messages"] == sum(counts.values()) and d["complete"] and d["start_ns"] == T0
    assert d["duration_ns"] == 1000 * (d["messages"] - 1)
    js = next(t for t in d["topics"] if t["topic"] == "/joint_states")
    assert js["type"] == "sensor_msgs/msg/JointState" and js["qos"] == "reliable/transient_local/keep_last 1000"
    lt = [m[2] for m in read_mcap(path) if m[0] == "/joint_states"]
    assert js["rate_hz"] == pytest.approx((ticks - 1) / ((lt[-1] - lt[0]) * 1e-9))
    assert js["type_hash"] == mcap_bag.type_hash("sensor_msgs/msg/JointState")
    types = {t["topic"]: t["type"] for t in d["topics"]}
    assert [types[t] for t in ("/trial_summary", "/trial_event", "/stiffness")] == [
        "rehab_interfaces/msg/TrialSummary", "rehab_interfaces/msg/TrialEvent", "rehab_interfaces/msg/StiffnessStamped"]
    assert d["scenario"]["name"] == "paper-3.3" and d["trials"] == [t.to_json() for t in res.trials]
    assert d["legacy_topics"] == [] and d["problems"] == []
    code, text, _ = bag("info", path, capsys=capsys)
    assert code == 0
    assert "Topic information: Topic: /clock" in text and "Count: 102" in text and "Storage id:        mcap" in text
    assert "Scenario:          paper-3.3" in text and "q_e1(T)" in text     # the per-trial table


def test_export_csv(tmp_path, run, capsys):
    sc, res = run
    path = session_bag(tmp_path / "e.mcap", sc, res)
    out = tmp_path / "js.csv"
    code, text, _ = bag("export", path, "--topic", "joint_states", "--csv", out, capsys=capsys)
    assert code == 0 and "102 rows" in text
    rows = list(csv.DictReader(out.open()))
    head = list(rows[0])
    assert head[:3] == ["log_time_ns", "publish_time_ns", "header_stamp_s"]
    assert head[3:] == ["header.stamp.sec", "header.stamp.nanosec", "header.frame_id", "name[0]", "name[1]",
                        "position[0]", "position[1]", "velocity[0]", "velocity[1]", "effort[0]", "effort[1]"]
    assert len(rows) == len(res.traces["t"])
    assert [float(r["position[0]"]) for r in rows] == [float(q[0]) for q in res.traces["q"]]   # repr round trip
    assert float(rows[5]["header_stamp_s"]) == pytest.approx(5 * sc.dt)
    code, text, _ = bag("export", path, "--topic", "/trial_summary", "--csv", tmp_path / "t.csv", capsys=capsys)
    rows = list(csv.DictReader((tmp_path / "t.csv").open()))
    assert code == 0 and [int(r["index"]) for r in rows] == [1, 2] and {r["law"] for r in rows} == {"compensated"}
    want = res.trials[1]
    assert [float(rows[1][f"tracking_error[{j}]"]) for j in (0, 1)] == list(want.tracking_error)
    assert [float(rows[1][f"mean_stiffness[{j}]"]) for j in range(4)] == [x for r in want.mean_stiffness for x in r]
    assert float(rows[1]["cost"]) == want.cost and float(rows[1]["w"]) == want.w and rows[1]["has_w"] == "True"
    code, text, _ = bag("export", path, "--topic", "stiffness", "--csv", tmp_path / "k.csv", capsys=capsys)
    rows = list(csv.DictReader((tmp_path / "k.csv").open()))
    assert code == 0 and list(rows[0])[3:] == ["header.stamp.sec", "header.stamp.nanosec", "header.frame_id",
                                               "k[0]", "k[1]", "k[2]", "k[3]"]
    K = res.traces["K"]         # (k11, k12, k22) per tick; the message holds the 2x2 row-major
    assert [[float(r[f"k[{j}]"]) for j in range(4)] for r in rows] == [[a, b, b, c] for a, b, c in K]
    assert [float(r["header_stamp_s"]) for r in rows] == pytest.approx([n * sc.dt for n in range(len(K))])
    code, _, err = bag("export", path, "--topic", "nope", "--csv", tmp_path / "n.csv", capsys=capsys)
    assert code == 1 and "no topic 'nope'" in err and "/joint_states" in err


def test_errors(tmp_path, capsys):
    code, _, err = bag("info", tmp_path / "missing.mcap", capsys=capsys)
    assert code == 1 and "no such file" in err
    (tmp_path / "text.mcap").write_text("hello")
    code, _, err = bag("info", tmp_path / "text.mcap", capsys=capsys)
    assert code == 1 and "not an MCAP file" in err
    plain = tmp_path / "plain.mcap"             # a valid MCAP file, but not rosbag2's
    with open(plain, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        w.finish()
    code, _, err = bag("info", plain, capsys=capsys)
    assert code == 1 and "not a rosbag2 bag" in err
    empty = tmp_path / "empty.mcap"             # a rosbag2 bag without a scenario: info yes, report no
    BagWriter(empty).open().close()
    code, text, _ = bag("info", empty, capsys=capsys)
    assert code == 0 and "Messages:          0" in text
    code, _, err = bag("report", empty, "--out", tmp_path / "x", capsys=capsys)
    assert code == 1 and "rehab_scenario" in err
    code, _, err = bag("recover", tmp_path / "missing.mcap", capsys=capsys)
    assert code == 1 and "no such file" in err


def test_recover_and_truncated_info(tmp_path, run, capsys):
    sc, res = run
    path = session_bag(tmp_path / "whole.mcap", sc, res)
    # a killed recorder: cut the file inside its summary section
    with open(path, "rb") as f:
        data_end = max(c.chunk_start_offset + c.chunk_length for c in make_reader(f).get_summary().chunk_indexes)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:data_end + 3])
    code, text, _ = bag("info", cut, capsys=capsys)
    assert code == 0 and "Truncated:" in text
    code, text, _ = bag("recover", cut, tmp_path / "fixed.mcap", "--compression", "zstd", capsys=capsys)
    assert code == 0 and "truncated" in text and "fixed.mcap" in text
    whole = read_rosbags(path)
    assert read_rosbags(tmp_path / "fixed.mcap") == whole
    assert read_mcap(tmp_path / "fixed.mcap") == read_mcap(path)
    code, _, _ = bag("report", tmp_path / "fixed.mcap", "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    assert code == 0       # the scenario record survived recovery


def test_a_cut_or_garbled_bag_gives_one_line_or_what_it_holds(tmp_path, run, capsys):
    """A bag cut anywhere in its last 64 bytes (the footer and closing magic), at chunk boundaries
    and in the middle, or with garbled bytes: info, report and export either read what the file
    holds (a truncated bag says so and names ``recover``) or fail with one ``error:`` line: never a
    traceback (an exception would escape bagtool.main and fail this test)."""
    sc, res = run
    whole = session_bag(tmp_path / "whole.mcap", sc, res).read_bytes()
    n = len(whole)
    cuts = sorted(set(range(n - 64, n)) | {8, 20, 100, n // 3, n // 2, 2 * n // 3})
    rng = __import__("random").Random(7)
    garbled = bytearray(whole)
    for _ in range(10):
        i = rng.randrange(100, n - 100)
        garbled[i:i + 16] = bytes(rng.randrange(256) for _ in range(16))
    variants = [(f"cut-{c}", whole[:c]) for c in cuts] + [("garbled", bytes(garbled))]
    for name, data in variants:
        path = tmp_path / f"{name}.mcap"
        path.write_bytes(data)
        for argv in (["info", path], ["report", path, "--out", tmp_path / f"r-{name}", "--no-plots"],
                     ["export", path, "--topic", "joint_states", "--csv", tmp_path / f"{name}.csv"]):
            code, out, err = bag(*argv, capsys=capsys)
            assert code in (0, 1, 3), (name, argv[0], code)
            if code == 1:
                assert err.count("error:") == 1 and err.startswith("error:"), (name, argv[0], err)
            elif name != "garbled" and len(data) < n:
                assert "recover" in out or "truncated" in out, (name, argv[0], out[-500:])


def test_module_entry_point(tmp_path, run):
    """``./rehab bag`` runs ``python -m rehab_bag.bagtool``."""
    sc, res = run
    path = session_bag(tmp_path / "m.mcap", sc, res)
    p = subprocess.run([sys.executable, "-m", "rehab_bag.bagtool", "info", str(path)], capture_output=True,
                       text=True, timeout=60)
    assert p.returncode == 0 and "/joint_states" in p.stdout, p.stderr
    p = subprocess.run([sys.executable, "-m", "rehab_bag.bagtool", "frobnicate"], capture_output=True, text=True,
                       timeout=60)
    assert p.returncode == 2


def test_the_bag_check_tells_missing_from_extra_messages(tmp_path):
    """Against the nodes' own counts: fewer in the bag is a loss, more is another publisher."""
    path = tmp_path / "counted.mcap"
    with BagWriter(path) as w:
        for topic, n in (("/joint_states", 5), ("/torque_command", 7), ("/stiffness", 3)):
            w.add_topic(topic, "rehab_interfaces/msg/StiffnessStamped", offered_qos_profiles=[topics.GRAPH_QOS])
            for k in range(n):
                w.write(topic, cdr(typed.stiffness_msg((1.0, 0.0, 1.0), msgs.stamp_of(k))), T0 + k)
    said = {"/robot_sim": {"published": {"/joint_states": 6, "/parameter_events": 9}},
            "/aan_controller": {"published": {"/torque_command": 5, "/stiffness": 3}}}
    chk = check.check_bag(str(path), said, strict=False, nodes=list(said))
    assert not chk["ok"] and chk["topics"] == {"/joint_states": 5, "/stiffness": 3, "/torque_command": 7}
    assert chk["verdict"] == ("missing 1 of /joint_states; "
                              "extra (not sent by the graph's nodes) 2 on /torque_command")
    with pytest.raises(check.BagCheckError, match="missing 1 of /joint_states; extra"):
        check.check_bag(str(path), said, strict=True, nodes=list(said))
    with pytest.raises(check.BagCheckError, match=r"no message counts from \['/patient_emulator'\]"):
        check.check_bag(str(path), said, nodes=["/patient_emulator"])
    exact = {"/n": {"published": {"/joint_states": 5, "/torque_command": 7, "/stiffness": 3}}}
    assert check.check_bag(str(path), exact)["verdict"].startswith("every message published is in the bag")


def test_info_shows_one_trial_table_per_robot_when_a_bag_holds_several(tmp_path, capsys):
    """Two robots' summaries in one bag (/finger1 on paper-3.1a, /finger2 on paper-3.1b): ``bag info``
    prints a table for each, with each one's w, and its JSON has them by namespace."""
    runs = {ns: offline.simulate(S.load(name, {"trial_period": 0.5, "trials": 2})).to_json()["trials"]
            for ns, name in (("/finger1", "paper-3.1a"), ("/finger2", "paper-3.1b"))}
    path = tmp_path / "two.mcap"
    k = 0
    with BagWriter(path) as w:
        for ns, trials in runs.items():
            topic = f"{ns}/{topics.TRIAL_SUMMARY}"
            for s in trials:
                m = _summary_msg(s)
                if not w.has_topic(topic):
                    w.add_topic(topic, type_name(m), offered_qos_profiles=[topics.GRAPH_QOS])
                w.write(topic, cdr(m), T0 + 1000 * k)
                k += 1
    code, text, _ = bag("info", path, capsys=capsys)
    assert code == 0
    for ns, w1 in (("/finger1", "0.400"), ("/finger2", "0.600")):
        part = text.split(f"robot {ns}: 2 trial(s)")[1].split("robot /")[0]
        assert part.count(w1) == 2, (ns, part)
    code, out, _ = bag("info", path, "--json", capsys=capsys)
    d = json.loads(out)
    assert {ns: [t["w"] for t in ts] for ns, ts in d["robots"].items()} == {"/finger1": [0.4, 0.4],
                                                                             "/finger2": [0.6, 0.6]}


def test_a_bag_of_one_robot_of_a_robots_session_takes_that_robots_scenario(tmp_path, capsys):
    """``./rehab session --robot finger1=paper-3.1a`` records the robot's scenario only as its own
    record (``rehab_scenario/finger1``): ``bag info`` still compares its trials with the paper's."""
    sc = S.load("paper-3.1a", {"trial_period": 0.5, "trials": 2})
    trials = offline.simulate(sc).to_json()["trials"]
    path = tmp_path / "one.mcap"
    with BagWriter(path) as w:
        w.add_metadata("rehab_scenario/finger1",
                       recorder.scenario_record("paper-3.1a", sc.to_param_file()["/**"]["ros__parameters"]))
        topic = f"/finger1/{topics.TRIAL_SUMMARY}"
        for k, s in enumerate(trials):
            m = _summary_msg(s)
            if not w.has_topic(topic):
                w.add_topic(topic, type_name(m), offered_qos_profiles=[topics.GRAPH_QOS])
            w.write(topic, cdr(m), T0 + 1000 * k)
    code, text, _ = bag("info", path, capsys=capsys)
    assert code == 0 and "scenario paper-3.1a  mode lockstep" in text and "changed from the preset" in text, text


_NUMERIC = {"boolean", "octet", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64", "int64", "float",
            "double"}


def test_the_shipped_foxglove_layout_plots_fields_the_graph_publishes():
    """Every panel of the layout tree has a configuration, and every message path in it (x axes included)
    names a graph topic and a field its message type has, by the installed class's own field types: a
    number, or an element of an array within its length (the graph's two joints for a JointState). It
    plots the trial summaries' tracking error, w and cost against their index, and K(t) against time by
    the stamp K shares with q(t)."""
    path = Path(__file__).resolve().parents[1] / "src" / "rehab_bag" / "config" / "foxglove_layout.json"
    doc = json.loads(path.read_text())

    def leaves(node):
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])
    assert sorted(leaves(doc["layout"])) == sorted(doc["configById"])
    plots = {k: c for k, c in doc["configById"].items() if k.startswith("Plot!")}
    paths = [p["value"] for c in plots.values() for p in c["paths"]]
    paths += [c["xAxisPath"]["value"] for c in plots.values() if "xAxisPath" in c]
    paths += [c["topicPath"] for c in doc["configById"].values() if "topicPath" in c]
    assert len(paths) > 10
    for p in paths:
        m = re.fullmatch(r"/([a-z_/]+?)(?:\.([a-z_]+)(?:\[(\d)\])?)?", p)
        assert m and m.group(1) in topics.GRAPH_TOPICS, p
        if m.group(2):
            kind = msgs.message_class(topics.GRAPH_TOPICS[m.group(1)]).get_fields_and_field_types().get(m.group(2))
            array = re.fullmatch(r"(\w+)\[(\d+)\]|sequence<(\w+)>", kind or "")
            if m.group(3) is None:
                assert kind in _NUMERIC, (p, kind)
            else:
                assert array and (array[1] or array[3]) in _NUMERIC, (p, kind)
                assert int(m.group(3)) < (int(array[2]) if array[2] else 2), p     # a sequence: per joint
    by_x: dict = {}         # x axis (a message path, or "timestamp") → what is plotted against it
    for c in plots.values():
        x = c["xAxisPath"]["value"] if c["xAxisVal"] == "custom" else c["xAxisVal"]
        by_x.setdefault(x, set()).update(q["value"] for q in c["paths"])
    assert {"/trial_summary.tracking_error[0]", "/trial_summary.tracking_error[1]", "/trial_summary.w",
            "/trial_summary.cost"} <= by_x["/trial_summary.index"]
    assert {"/stiffness.k[0]", "/stiffness.k[1]", "/stiffness.k[3]", "/joint_states.position[0]"} <= by_x["timestamp"]
    assert {q["timestampMethod"] for c in plots.values() if c["xAxisVal"] == "timestamp" for q in c["paths"]} == {
        "headerStamp"}


def test_the_docs_table_of_topics_is_the_graphs():
    """docs/bags.md's table of the graph's topics names each topic of topics.GRAPH_TOPICS with its type
    (and no other topic), as the recorder subscribes them."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "bags.md").read_text()
    table = text.split("## The graph's topics in a bag", 1)[1].split("\n\n")[2]
    rows = dict(re.findall(r"^\| `([a-z_/]+)` \| `([a-z_]+/msg/[A-Za-z0-9]+)` \|", table, re.M))
    assert rows == topics.GRAPH_TOPICS


# ------------------------------------------------------------------------------------------------
# hostile and stopped bags (issue 23): one line or a partial report that says what is missing
# ------------------------------------------------------------------------------------------------

def _summary_msg(s, form="typed"):
    """A trial_summary message of the summary dict ``s`` (legacy: any value, ``s`` as the JSON text of the
    ``json`` value if it is a string)."""
    if form == "typed":
        return typed.summary_msg(s, stamp=msgs.stamp_of(0), law="compensated", period=0.5)
    if isinstance(s, str):
        return legacy_status("trial_summary", "x", {"json": s})
    return legacy_status("trial_summary", f"trial {s.get('index')}", {"index": s.get("index"), "json": json.dumps(s)})


def _put_summaries(w, topic, summaries, t0=T0 + 10 ** 9, form="typed"):
    for k, s in enumerate(summaries):
        m = _summary_msg(s, form)
        if not w.has_topic(topic):
            w.add_topic(topic, type_name(m), offered_qos_profiles=[topics.GRAPH_QOS])
        w.write(topic, cdr(m), t0 + k)


@pytest.mark.parametrize("stop", ["in trial 1", "in trial 2"])
def test_a_session_stopped_mid_trial_gives_a_partial_report(tmp_path, run, capsys, stop):
    """Ctrl-C during a trial: before, ``bag report`` raised ``TypeError: 'NoneType' object is not
    subscriptable`` (the unfinished trial's metrics are null and went into the table) when no trial had
    ended. Now the report holds what was recorded and says what is missing: the unfinished trial, the
    session_end event."""
    sc, res = run
    N = sc.steps_per_trial
    upto = N // 2 if stop == "in trial 1" else (N + 1) + N // 2
    path = session_bag(tmp_path / "stopped.mcap", sc, res, upto=upto)
    code, text, err = bag("report", path, "--out", tmp_path / "r", "--json", tmp_path / "s.json", capsys=capsys)
    assert code == 0 and not err, err
    summary = json.loads((tmp_path / "s.json").read_text())
    missing = summary["check"]["missing"]
    assert any("session_end" in m for m in missing) and summary["saturated_steps"] is None
    if stop == "in trial 1":        # no summary at all: the trial is recomputed, its end is unknown
        assert summary["trials"][0]["tracking_error"] is None and summary["check"]["ok"] is None
        assert "trial 1: not in the table: tracking_error missing" in text
        assert any(m.startswith(f"trial 1: joint_states of tick {N},") for m in missing), missing
    else:                           # trial 1's summary is tabled; trial 2 never ended
        assert [t["index"] for t in summary["trials"]] == [1] and "agrees" in text
        assert any(m.startswith("trial 2: joint_states of tick") for m in missing)
    assert len(list((tmp_path / "r").glob("*.png"))) == 4
    code, text, err = bag("info", path, capsys=capsys)
    assert code == 0 and not err


def test_summaries_of_the_wrong_type_in_a_legacy_bag_are_named_not_raised(tmp_path, run, capsys):
    """A stranger's legacy trial_summary messages (DiagnosticStatus with a ``json`` value): fields of the
    wrong type, JSON that does not parse, no index. Before: TypeError/ValueError tracebacks from the
    table and the cross-check. Now each is named; the report compares what it can and disagrees where a
    recorded value is no number."""
    sc, res = run
    good = [t.to_json() for t in res.trials]
    bad = [dict(good[0], tracking_error="abc", w="0.4"), dict(good[1], mean_stiffness=5, cost=[1, 2])]
    junk = lambda w: _put_summaries(w, "/" + topics.TRIAL_SUMMARY, ["{not json", json.dumps({"index": "x"}),  # noqa: E731
                                                                     json.dumps([1, 2]), {"index": True}], form="legacy")
    path = session_bag(tmp_path / "legacy.mcap", sc, res, summaries=bad, extra=junk, form="legacy")
    code, text, err = bag("report", path, "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    assert code == 3 and not err and "DISAGREES" in text, err
    assert "trial 1: not in the table: tracking_error is 'abc', not a pair of finite numbers; w is '0.4'" in text
    assert ("trial 2: not in the table: mean_stiffness is 5, not a 2x2 matrix of finite numbers; cost is [1, 2]"
            in text)
    c = json.loads((tmp_path / "r" / "summary.json").read_text())["check"]
    assert "trial 1: the recorded tracking_error is 'abc', not numbers" in c["missing"]
    assert ("/trial_summary: 4 message(s) hold no trial summary, left out: message 1 (JSONDecodeError), message 2 "
            "(no trial index: 'x'), message 3 (no trial index), message 4 (no trial index: True)") in c["missing"]
    code, text, err = bag("info", path, capsys=capsys)
    assert code == 0 and not err and "not in the table" in text and "hold no trial summary" in text


def test_malformed_typed_messages_are_named_not_raised(tmp_path, run, capsys):
    """TrialSummary messages a stranger (or a broken controller) sent: index 0, NaN where the table needs
    a measured value, an infinite cost, bytes that are no TrialSummary; a K(t) stamped off the tick grid;
    another type on the topic. Each is said in one line, left out of what it cannot be used for; the
    report compares the rest and disagrees where a recorded value is no finite number."""
    sc, res = run
    nan, inf = float("nan"), float("inf")
    good = [t.to_json() for t in res.trials]
    bad = [dict(good[0], tracking_error=None, w=nan),
           dict(good[1], cost=inf, mean_stiffness=[[nan, 0.0], [0.0, 1.0]])]
    off = sc.ticks.tick_at(0, 1)            # trial 1's second K, stamped 1 ns off its state's

    def junk(w):
        _put_summaries(w, "/" + topics.TRIAL_SUMMARY, [dict(good[0], index=0)])
        w.write("/" + topics.TRIAL_SUMMARY, cdr(_summary_msg(good[1]))[:40], T0 + 10 ** 9 + 1)     # cut short

    path = session_bag(tmp_path / "typed.mcap", sc, res, summaries=bad, extra=junk, stamp_shift={off: 1})
    code, text, err = bag("report", path, "--out", tmp_path / "r", "--no-plots", capsys=capsys)
    assert code == 3 and not err and "DISAGREES" in text, err
    assert "trial 1: not in the table: tracking_error missing; w is nan, not a finite number or null" in text
    assert "trial 2: not in the table: mean_stiffness is [[nan, 0.0], [0.0, 1.0]], not a 2x2 matrix of finite " \
           "numbers; cost is inf, not a finite number" in text
    summary = json.loads((tmp_path / "r" / "summary.json").read_text())
    c = summary["check"]
    assert "/trial_summary: 1 message(s) hold no trial summary, left out: message 1 (no trial index: 0)" in c["missing"]
    assert "/trial_summary: 1 message(s) that do not decode with its schema, left out" in c["missing"]
    assert "1 message(s) of the raw topics are not the graph's (wrong type, fields or stamp): left out" in c["missing"]
    assert "trial 1: stiffness of some ticks" in c["missing"]
    assert c["trials"][1]["cost"] == inf and math.isnan(c["trials"][1]["mean_stiffness"])
    assert c["trials"][1]["tracking_error"] == 0.0 and "tracking_error" not in c["trials"][0]   # not recorded
    assert [t["index"] for t in summary["trials"]] == [1, 2]
    # another type on the graph's topic: each message named, none read
    other = tmp_path / "other.mcap"
    with BagWriter(other) as w:
        w.add_topic("/trial_summary", "std_msgs/msg/String", offered_qos_profiles=[topics.GRAPH_QOS])
        w.write("/trial_summary", cdr(String(data='{"index": 1}')), T0)
    code, text, err = bag("info", other, capsys=capsys)
    assert code == 0 and not err
    assert "/trial_summary: 1 message(s) hold no trial summary, left out: message 1 (a 'std_msgs/msg/String')" in text


def _renamed(type_name: str, old: str, new: str) -> bytes:
    """The installed definition of ``type_name`` with its declaration ``old`` written ``new`` (still the
    same CDR: a field renamed)."""
    text = mcap_bag.message_definition(type_name)[1]
    head, sep, rest = text.partition("\n" + "=" * 80 + "\n")
    assert old in head
    return (head.replace(old, new, 1) + sep + rest).encode()


def test_a_bad_schema_text_leaves_its_topic_out_and_says_so(tmp_path, run, capsys):
    """A channel whose schema text does not parse, does not describe its messages, or, under the name of
    one of the graph's typed messages, declares other fields than the installed definition (a text
    that would still decode the bytes, a field renamed, included): its topic is left out, one line says
    why. Before, the decoder's exception (or an AttributeError on the decoded message) was a traceback."""
    sc, res = run
    summary_t, stiffness_t = topics.GRAPH_TOPICS[topics.TRIAL_SUMMARY], topics.GRAPH_TOPICS[topics.STIFFNESS]

    def bad_schemas(w):
        w.add_topic("/" + topics.TRIAL_SUMMARY, summary_t, offered_qos_profiles=[topics.GRAPH_QOS],
                    schema=(summary_t, "ros2msg", b"this is [[ not a msg ((\n"))
        w.add_topic("/" + topics.STIFFNESS, stiffness_t, offered_qos_profiles=[topics.GRAPH_QOS],
                    schema=(stiffness_t, "ros2msg", _renamed(stiffness_t, "float64[4] k ", "float64[4] kk ")))
        w.add_topic("/" + topics.JOINT_STATES, "sensor_msgs/msg/JointState", offered_qos_profiles=[topics.GRAPH_QOS],
                    schema=("sensor_msgs/msg/JointState", "ros2msg", b"float64 only_this\n"))
        w.add_topic("/" + topics.INTERACTION, "sensor_msgs/msg/JointState", offered_qos_profiles=[topics.GRAPH_QOS],
                    schema=("sensor_msgs/msg/JointState", "ros2msg", b"this is [[ not a msg ((\n"))
    path = session_bag(tmp_path / "schema.mcap", sc, res, extra=bad_schemas)
    said = (f"/trial_summary: its schema '{summary_t}' does not match the installed {summary_t}: its declaration 1 "
            f"is 'this is [[ not a msg ((', not 'std_msgs/Header header': its messages are left out",
            f"/stiffness: its schema '{stiffness_t}' does not match the installed {stiffness_t}: its declaration 2 is "
            f"'float64[4] kk', not 'float64[4] k': its messages are left out",
            "/interaction_torque: its schema 'sensor_msgs/msg/JointState' does not parse")
    for argv in (["report", path, "--out", tmp_path / "r", "--no-plots"], ["info", path]):
        code, text, err = bag(*argv, capsys=capsys)
        assert code == 0 and not err, err
        assert said[0] in text and (argv[0] == "info" or all(s in text for s in said)), text
    c = json.loads((tmp_path / "r" / "summary.json").read_text())["check"]
    assert set(said[:2]) == {m for m in c["missing"] if m.startswith(("/trial_summary", "/stiffness"))}
    assert any(m.startswith(said[2]) for m in c["missing"])
    assert any("message(s) of the raw topics are not the graph's" in m or "/joint_states:" in m for m in c["missing"])
    assert "raw topics only" in c["source"] and c["trials"] == []       # nothing left to recompute a trial from
    # an export of a topic whose every message was left out says why, in one line, not an empty table
    code, text, err = bag("export", path, "--topic", "/stiffness", "--csv", tmp_path / "k.csv", capsys=capsys)
    assert code != 0 and said[1] in err and "Traceback" not in err and not (tmp_path / "k.csv").exists(), (code, err)


def test_output_paths_that_cannot_be_made_are_one_line_before_any_work(tmp_path, run, capsys):
    """``--out`` / ``--json`` under a file, or ``--json`` naming a directory: exit 2 and one line, nothing
    written (before: the report was computed and written, then an OSError)."""
    sc, res = run
    path = session_bag(tmp_path / "b.mcap", sc, res)
    afile = tmp_path / "a-file"
    afile.write_text("x")
    for argv, said in ((["--out", afile / "out"], "--out"), (["--out", tmp_path / "r", "--json", afile / "d" / "s.json"],
                                                              "--json"),
                       (["--out", tmp_path / "r", "--json", tmp_path], "is a directory")):
        code, out, err = bag("report", path, "--no-plots", *argv, capsys=capsys)
        assert code == 2 and err.count("\n") == 1 and err.startswith("error:") and said in err, err
        assert not out and not (tmp_path / "r" / "summary.json").exists()


def _two_robot_bag(tmp_path, run, ghost_ns, name="two.mcap", records=True):
    sc, res = run
    good = [t.to_json() for t in res.trials]
    return session_bag(tmp_path / name, sc, res, namespace="/finger1",
                       extra=lambda w: (w.add_metadata("rehab_scenario/finger1", recorder.scenario_record(
                           sc.name, dict(sc.values)) | {"namespace": "/finger1"}) if records else None,
                           _put_summaries(w, f"{ghost_ns}/{topics.TRIAL_SUMMARY}", good)))


def test_a_namespace_from_a_bag_never_becomes_a_path_outside_out(tmp_path, run, capsys):
    """A channel named ``/../../../outside/trial_summary``: before, its report went to
    ``OUT/../../../outside``. Now it is mapped to ``OUT/mapped-outside`` and the report says so; the
    scenario's name is a file name's too."""
    path = _two_robot_bag(tmp_path, run, "/../../../outside")
    out = tmp_path / "a" / "b" / "c" / "out"
    code, text, err = bag("report", path, "--out", out, "--no-plots", "--json", out / "s.json", capsys=capsys)
    assert code == 0 and not err, err
    assert f"note: robot '/../../../outside' is not a ROS namespace: its report goes to {out / 'mapped-outside'}" in text
    made = sorted(str(p.relative_to(tmp_path)) for p in tmp_path.rglob("*") if p.is_file())
    assert made == ["a/b/c/out/finger1/summary.json", "a/b/c/out/mapped-outside/summary.json", "a/b/c/out/s.json",
                    "two.mcap"], made
    d = json.loads((out / "s.json").read_text())
    assert d["robots"]["/../../../outside"]["report_dir"] == str(out / "mapped-outside") and d["notes"]


@settings(max_examples=200, deadline=None)
@given(st.lists(st.text(alphabet="/.a_Z9 ~%\\-:", min_size=0, max_size=12), min_size=1, max_size=4, unique=True))
def test_robot_dirs_stay_under_out_for_any_name(namespaces):
    """Hypothesis: any namespace strings: each robot's directory is under OUT (never OUT's parent or
    elsewhere), distinct, a ROS namespace kept as its path and any other name mapped (and noted)."""
    out = Path("/tmp/never-made/out")
    dirs, notes = bagtool.robot_dirs(out, namespaces)
    assert len(set(dirs.values())) == len(namespaces)
    for ns, d in dirs.items():
        assert d == out or out in d.parents
        assert ".." not in d.relative_to(out).parts
        parts = [p for p in ns.split("/") if p]
        ros = lambda n: n in ("", "/" + "/".join(x for x in n.split("/") if x)) and all(  # noqa: E731
            re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*", x) for x in n.split("/") if x)
        first = not any(ros(o) and [x for x in o.split("/") if x] == parts for o in namespaces[:namespaces.index(ns)])
        if ros(ns) and first:                           # a ROS namespace: its path as it is
            assert d == out.joinpath(*parts)
        else:                                       # anything else, or a second name for one path: mapped
            assert d.name.startswith("mapped-") and any(repr(ns) in n for n in notes)


def test_a_scenario_name_from_a_bag_is_not_a_path(tmp_path, run, capsys):
    sc, res = run
    evil = session_bag(tmp_path / "evil.mcap", sc, res, extra=lambda w: w.add_metadata(   # the last record wins
        mcap_bag.SCENARIO_RECORD, recorder.scenario_record("../../../x", dict(sc.values))))
    out = tmp_path / "deep" / "er" / "out"
    code, text, err = bag("report", evil, "--out", out, capsys=capsys)
    assert code == 0, err
    assert sorted(p.name for p in out.glob("*.png")) == sorted(f"_.._.._x_{n}.png" for n in (
        "interaction_torque", "joint_angles", "stiffness", "tracking_error"))
    assert not list(tmp_path.glob("*.png")) and not list((tmp_path / "deep").glob("*.png"))
    assert "note: the scenario's name '../../../x' is not a file name" in text


def test_info_marks_a_namespace_no_session_wrote(tmp_path, run, capsys):
    """A stranger publishing /ghost/trial_summary into a session's bag: before, ``bag info`` listed a
    robot /ghost like the session's own. Now it is marked (and listed in the JSON)."""
    sc, res = run
    good = [t.to_json() for t in res.trials]
    root = session_bag(tmp_path / "root.mcap", sc, res,
                       extra=lambda w: _put_summaries(w, f"/ghost/{topics.TRIAL_SUMMARY}", good))
    two = _two_robot_bag(tmp_path, run, "/ghost")
    for path, session_ns in ((root, "/"), (two, "/finger1")):
        code, text, _ = bag("info", path, capsys=capsys)
        assert code == 0
        assert f"robot /ghost: 2 trial(s) (bag report --namespace /ghost for its report) {bagtool.NOT_A_SESSIONS}" in text
        assert f"robot {session_ns}: 2 trial(s)\n" in text or f"robot {session_ns}: 2 trial(s) (" in text
        assert text.count("not the session's") == 1
        code, out, _ = bag("info", path, "--json", capsys=capsys)
        assert json.loads(out)["namespaces_no_session_wrote"] == ["/ghost"]
    code, text, _ = bag("report", two, "--out", tmp_path / "r2", "--no-plots", capsys=capsys)
    assert f"robot /ghost: {bagtool.NOT_A_SESSIONS}" in text and "robot /finger1:\n" in text
