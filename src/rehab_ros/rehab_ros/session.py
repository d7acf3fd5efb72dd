"""``./rehab session``: run a scenario through the node graph as separate processes.

Starts the same executables ``ros2 run`` would (resolved through the ament index), in one of the
layouts, on a session-private ``ROS_DOMAIN_ID`` with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``;
prints a line per trial; stops every process with SIGTERM (no orphans, shared memory released);
writes the same JSON summary as ``./rehab offline`` with ``"mode"`` set.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

LAYOUTS = {
    # one process per node (default)
    "nodes": [("robot_sim_node", "robot_sim_node", []), ("aan_controller", "force_observer", []),
              ("aan_controller", "aan_controller", []), ("patient_emulator", "patient_emulator", [])],
    # robot side and control side, as a deployment composes them
    "sides": [("rehab_ros", "graph", ["--nodes", "robot_sim,patient_emulator"]),
              ("rehab_ros", "graph", ["--nodes", "force_observer,aan_controller"])],
    # everything in one process
    "single": [("rehab_ros", "graph", ["--nodes", "robot_sim,force_observer,aan_controller,patient_emulator"])],
}


class SessionError(RuntimeError):
    pass


def executable(pkg: str, exe: str) -> str:
    """``<prefix>/lib/<pkg>/<exe>``, found the way ros2run finds it."""
    from ament_index_python.packages import PackageNotFoundError, get_package_prefix
    try:
        prefix = get_package_prefix(pkg)
    except PackageNotFoundError:
        raise SessionError(f"package {pkg!r} is not on AMENT_PREFIX_PATH; build and source ros2_ws") from None
    path = Path(prefix) / "lib" / pkg / exe
    if not os.access(path, os.X_OK):
        raise SessionError(f"no executable {exe!r} in {path.parent}")
    return str(path)


def fastdds_profile() -> str:
    """The graph's Fast DDS timing profile (share/rehab_ros/config/fastdds.xml): 50 ms heartbeats, so
    a node's end-of-session linger takes milliseconds, not the default 3 s heartbeat period."""
    from ament_index_python.packages import get_package_share_directory
    return str(Path(get_package_share_directory("rehab_ros")) / "config" / "fastdds.xml")


_held_locks: dict = {}


def allocate_domain() -> int:
    """A ROS_DOMAIN_ID in 1..101 that no other session or test on this machine holds.

    Held with an flock for the life of this process (released at exit, even on a crash): random IDs
    alone collide, and two graphs on one domain consume each other's messages.
    """
    import fcntl
    lock_dir = Path(tempfile.gettempdir()) / "rehab-domains"
    lock_dir.mkdir(exist_ok=True)
    ids = list(range(1, 102))
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(ids)
    for i in ids:
        f = open(lock_dir / f"{i}.lock", "w")
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            f.close()
            continue
        _held_locks[i] = f
        return i
    raise SessionError("no free ROS_DOMAIN_ID in 1..101 on this machine")


def release_domain(i: int) -> None:
    f = _held_locks.pop(i, None)
    if f:
        f.close()


def session_env(domain_id: int | None = None, log_dir: str | None = None) -> dict:
    env = dict(os.environ)
    if domain_id is None:
        domain_id = allocate_domain()
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", fastdds_profile())
    if log_dir:
        env["ROS_LOG_DIR"] = log_dir
    return env


def run_session(scenario_ref: str, *, mode: str = "lockstep", layout: str = "nodes", bag: str | None = None,
                domain_id: int | None = None, timeout: float = 600.0, quiet: bool = False,
                overrides: dict | None = None) -> dict:
    """Run the graph on a scenario; returns the JSON summary (raises :class:`SessionError`)."""
    import rclpy
    from aan_core import scenario as S
    from rehab_ros import msgs, runner, topics
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

    if layout not in LAYOUTS:
        raise SessionError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    path = S.resolve(scenario_ref)
    sc = S.load(path, overrides)
    work = Path(tempfile.mkdtemp(prefix="rehab-session-"))
    env = session_env(domain_id, str(work / "log"))
    params = work / "scenario.yaml"
    # The scenario as the nodes read it, with every value resolved (overrides included).
    import yaml
    tree = sc.to_param_file()
    tree["/**"]["ros__parameters"] |= {"graph.mode": mode, "graph.state_subscribers": 3 + (1 if bag else 0),
                                     "graph.observers": 1 + (1 if bag else 0)}
    params.write_text(yaml.safe_dump(tree, sort_keys=True))
    ros_args = ["--ros-args", "--params-file", str(params)]
    procs = []

    def start(pkg, exe, extra, tag, more_ros=()):
        log = open(work / f"{tag}.log", "w")
        p = subprocess.Popen([executable(pkg, exe), *extra, *ros_args, *more_ros], env=env, stdout=log,
                             stderr=subprocess.STDOUT, start_new_session=True)
        procs.append((tag, p, log))

    os.environ["ROS_DOMAIN_ID"] = env["ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = env["ROS_AUTOMATIC_DISCOVERY_RANGE"]
    os.environ["FASTRTPS_DEFAULT_PROFILES_FILE"] = env["FASTRTPS_DEFAULT_PROFILES_FILE"]
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = None
    summaries, events = [], {}

    def on_summary(m):
        summaries.append(msgs.status_values(m)["json"])

    diagnostics: dict = {}

    def on_diagnostics(arr):
        # keep each node's latest counters (its message count only grows)
        for st in arr.status:
            vals = msgs.status_values(st)
            sent = vals.get("published") or {}
            old = diagnostics.get(st.name)
            if old is None or sum(sent.values()) >= sum((old.get("published") or {}).values()):
                diagnostics[st.name] = vals | {"message": st.message, "level": int.from_bytes(st.level, "little")
                                               if isinstance(st.level, bytes) else int(st.level)}

    recorded: dict = {}

    def on_recorder_status(m):
        recorded.clear()
        recorded.update(json.loads(m.data)["topics"])

    def on_event(m):
        # first arrival of each kind (start/end of every trial, session_end), on the steady clock
        events.setdefault(m.message, (time.monotonic(), msgs.status_values(m)))

    try:
        node = rclpy.create_node("session_supervisor", context=ctx)
        node.create_subscription(DiagnosticStatus, topics.TRIAL_SUMMARY, on_summary, topics.GRAPH_QOS)
        node.create_subscription(DiagnosticStatus, topics.TRIAL_EVENT, on_event, topics.GRAPH_QOS)
        node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, on_diagnostics, topics.GRAPH_QOS)
        if bag:
            from std_msgs.msg import String
            from rehab_ros.recorder import STATUS_TOPIC
            node.create_subscription(String, STATUS_TOPIC, on_recorder_status, 10)
        ex = runner.make_executor(ctx)
        ex.add_node(node)
        if bag:
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            start("rehab_ros", "bag_recorder", [], "bag_recorder",
                  ("-p", f"output:={Path(bag).resolve()}", "-p", f"scenario_name:={sc.name}"))
        for k, (pkg, exe, extra) in enumerate(LAYOUTS[layout]):
            start(pkg, exe, extra, f"{exe}{k}")
        t0 = time.monotonic()
        shown = 0
        while True:
            ex.spin_once(timeout_sec=0.05)
            while shown < len(summaries):
                t = summaries[shown]
                shown += 1
                if not quiet:
                    e = t["tracking_error"]
                    w = "-" if t["w"] is None else f"{t['w']:.3f}"
                    print(f"trial {t['index']}/{sc.trials}: w = {w}  q_e(T) = [{e[0]:.4f}, {e[1]:.4f}] rad  "
                          f"({time.monotonic() - t0:.1f} s)", flush=True)
            graph_procs = [p for tag, p, _ in procs if tag != "bag_recorder"]
            failed = [(tag, p) for tag, p, _ in procs if p.poll() not in (None, 0)]
            if failed:
                tag, p = failed[0]
                tail = (work / f"{tag}.log").read_text()[-2000:]
                states = ", ".join(f"{t}: {'running' if q.poll() is None else 'exit ' + str(q.returncode)}"
                                   for t, q, _ in procs)
                raise SessionError(f"process {tag} exited with {p.returncode} ({states}); its log "
                                   f"({work / (tag + '.log')}) ends:\n{tail}")
            if all(p.poll() == 0 for p in graph_procs) and len(summaries) >= sc.trials:
                break
            if time.monotonic() - t0 > timeout:
                states = ", ".join(f"{t}: {'running' if q.poll() is None else 'exit ' + str(q.returncode)}"
                                   for t, q, _ in procs)
                raise SessionError(f"session did not finish within {timeout} s ({states}; "
                                   f"{len(summaries)}/{sc.trials} trial summaries received; logs in {work})")
        result = {"scenario": sc.name, "mode": mode, "layout": layout, "dt": sc.dt,
                  "trial_period": sc.trial_period, "domain_id": int(env["ROS_DOMAIN_ID"]),
                  "wall_time_s": time.monotonic() - t0,
                  "startup_s": events["start"][0] - t0 if "start" in events else None,
                  "run_s": (events["session_end"][0] - events["start"][0]
                            if "start" in events and "session_end" in events else None),
                  "session_end": events.get("session_end", (None, {}))[1],
                  "trials": sorted(summaries, key=lambda t: t["index"])}
        result["nodes"] = diagnostics
        if bag:
            # let the recorder drain its queues before it is stopped (it may lag the graph)
            want = published_counts(diagnostics)
            t_drain = last_change = time.monotonic()
            seen = None
            while any(recorded.get(t, 0) < n for t, n in want.items()):
                ex.spin_once(timeout_sec=0.05)
                if recorded != seen:
                    seen, last_change = dict(recorded), time.monotonic()
                elif time.monotonic() - last_change > 3.0:
                    break           # it stopped moving: what is missing is lost (check_bag says what)
            result["recorder_drain_s"] = time.monotonic() - t_drain
            stop_process(procs, "bag_recorder")
            result["bag"] = bag
            result["bag_check"] = check_bag(bag, diagnostics, strict=(mode == "lockstep"))
        return result
    finally:
        for tag, p, log in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for tag, p, log in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait()
            log.close()
        if node is not None:
            node.destroy_node()
        ctx.try_shutdown()
        if domain_id is None:
            release_domain(int(env["ROS_DOMAIN_ID"]))


def stop_process(procs, tag: str, timeout: float = 20.0) -> None:
    """SIGTERM one process of the session and wait for it (the recorder closes its file on it)."""
    for t, p, _ in procs:
        if t == tag and p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                raise SessionError(f"{tag} did not stop within {timeout} s of SIGTERM") from None


def bag_counts(path: str) -> dict:
    """``{topic: messages}`` from the summary of a complete MCAP file."""
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    if summary is None or summary.statistics is None:
        raise SessionError(f"{path} has no summary: the recorder did not close it")
    out: dict = {}
    for cid, n in summary.statistics.channel_message_counts.items():
        topic = summary.channels[cid].topic
        out[topic] = out.get(topic, 0) + n
    return out


def published_counts(diagnostics: dict) -> dict:
    """``{topic: messages}`` the graph's nodes report having sent (their final diagnostics), without
    /parameter_events (sent by rclpy itself at start-up, volatile, before any recorder can listen)."""
    sent: dict = {}
    for vals in diagnostics.values():
        for topic, n in (vals.get("published") or {}).items():
            if not topic.endswith("/parameter_events"):
                sent[topic] = sent.get(topic, 0) + n
    return sent


def check_bag(path: str, diagnostics: dict, strict: bool = True) -> dict:
    """Compare, per graph topic, the messages the nodes say they sent with those in the bag.

    ``strict`` (lockstep): any difference raises :class:`SessionError` naming the topics.
    """
    sent = published_counts(diagnostics)
    have = bag_counts(path)
    graph = sorted(sent)
    diff = {t: {"published": sent[t], "recorded": have.get(t, 0)} for t in graph if sent[t] != have.get(t, 0)}
    if strict and diff:
        raise SessionError(f"the bag {path} does not hold every message published: {diff}")
    return {"ok": not diff, "topics": {t: have.get(t, 0) for t in graph}, "differences": diff,
            "extra_topics": {t: n for t, n in have.items() if t not in sent}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab session", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario")
    ap.add_argument("--bag", help="record every message to this .mcap file (default: bags/<scenario>-<time>.mcap)")
    ap.add_argument("--no-bag", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--layout", choices=tuple(LAYOUTS), default="nodes")
    ap.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="override one scenario parameter (repeatable), e.g. --set trials=2")
    ap.add_argument("--domain-id", type=int)
    ap.add_argument("--timeout", type=float, default=1800.0)
    a = ap.parse_args(argv)
    from aan_core import cli, report, scenario as S
    bag = None
    if not a.no_bag and recorder_available():
        bag = a.bag or str(Path("bags") / f"{Path(str(a.scenario)).stem}-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    try:
        res = run_session(a.scenario, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id,
                          timeout=a.timeout, overrides=cli.parse_overrides(a.set))
    except (SessionError, S.ScenarioError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(report.table(res))
    if res.get("session_end"):
        print("plant:", json.dumps(res["session_end"]))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {a.json}")
    if bag:
        chk = res["bag_check"]
        n = sum(chk["topics"].values())
        print(f"recorded {bag}: {n} messages on {len(chk['topics'])} graph topics, "
              + ("every message published is in the bag" if chk["ok"] else f"DIFFERENCES {chk['differences']}"))
    return 0


def recorder_available() -> bool:
    try:
        executable("rehab_ros", "bag_recorder")
        import rehab_ros.recorder  # noqa: F401
        return True
    except (SessionError, ImportError):
        return False


if __name__ == "__main__":
    raise SystemExit(main())
