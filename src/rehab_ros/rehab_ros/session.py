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
import shutil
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


def lock_dir() -> Path:
    """Where this machine's sessions, benchmarks and tests keep their per-domain lock files."""
    d = Path(tempfile.gettempdir()) / "rehab-domains"
    d.mkdir(exist_ok=True)
    return d


def _lock(i: int, reentrant: bool = False) -> bool:
    """flock domain ``i`` for this process; ``reentrant``: one this process holds counts as taken."""
    import fcntl
    if i in _held_locks:
        return reentrant
    f = open(lock_dir() / f"{i}.lock", "w")
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return False
    _held_locks[i] = f
    return True


def allocate_domain(prefer: int | None = None) -> int:
    """A ROS_DOMAIN_ID in 1..101 that no other session or test on this machine holds (``prefer``:
    that one, or :class:`SessionError` if another process holds it).

    Held with an flock for the life of this process (released at exit, even on a crash): random IDs
    alone collide, and two graphs on one domain consume each other's messages.
    """
    if prefer is not None:
        if not _lock(prefer, reentrant=True):
            raise SessionError(f"ROS_DOMAIN_ID {prefer} is held by another session or test on this machine")
        return prefer
    ids = list(range(1, 102))
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(ids)
    for i in ids:
        if _lock(i):
            return i
    raise SessionError("no free ROS_DOMAIN_ID in 1..101 on this machine")


def release_domain(i: int) -> None:
    f = _held_locks.pop(i, None)
    if f:
        f.close()


def domain_lock_fd(i: int) -> int:
    """The descriptor of this process's lock on domain ``i``, for ``Popen(pass_fds=...)``: a child
    holding it keeps the domain taken until it exits, so processes left behind by a killed session
    or benchmark are never joined by the next run."""
    return _held_locks[i].fileno()


def session_env(domain_id: int, log_dir: str | None = None) -> dict:
    """The environment of a session's processes: its domain, LOCALHOST discovery unless the caller
    chose otherwise, the graph's Fast DDS profile, single-threaded BLAS."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", fastdds_profile())
    # 2x2 models gain nothing from BLAS threads, but a worker that scipy's observer design woke
    # spins on for ~0.1 s: a stolen core at the start of a run on a 2-core machine
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    if log_dir:
        env["ROS_LOG_DIR"] = log_dir
    return env


class _Supervisor:
    """The session's own node: trial summaries and events, every node's final diagnostics, the
    recorder's progress."""

    def __init__(self, ctx, with_recorder: bool):
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rehab_ros import runner, topics
        self.summaries: list = []
        self.events: dict = {}
        self.diagnostics: dict = {}
        self.recorded: dict = {}
        self.node = rclpy.create_node("session_supervisor", context=ctx)
        n = self.node
        n.create_subscription(DiagnosticStatus, topics.TRIAL_SUMMARY, self.on_summary, topics.GRAPH_QOS)
        n.create_subscription(DiagnosticStatus, topics.TRIAL_EVENT, self.on_event, topics.GRAPH_QOS)
        n.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.on_diagnostics, topics.GRAPH_QOS)
        if with_recorder:
            from std_msgs.msg import String
            from rehab_ros.recorder import STATUS_TOPIC
            n.create_subscription(String, STATUS_TOPIC, self.on_recorder_status, 10)
        self.executor = runner.make_executor(ctx)
        self.executor.add_node(n)

    def spin(self, timeout: float = 0.05):
        self.executor.spin_once(timeout_sec=timeout)

    def on_summary(self, m):
        from rehab_ros import msgs
        self.summaries.append(msgs.status_values(m)["json"])

    def on_event(self, m):
        # first arrival of each kind (start/end of every trial, session_end), on the steady clock
        from rehab_ros import msgs
        self.events.setdefault(m.message, (time.monotonic(), msgs.status_values(m)))

    def on_diagnostics(self, arr):
        # a node's final status (session complete, or its error) is the last it sends
        from rehab_ros import msgs
        for st in arr.status:
            self.diagnostics[st.name] = msgs.status_values(st) | {"message": st.message, "level": _level(st.level)}

    def on_recorder_status(self, m):
        self.recorded = json.loads(m.data)["topics"]

    def final(self, names) -> bool:
        """Every node in ``names`` (fully qualified) has sent its end-of-session diagnostics."""
        return all(self.diagnostics.get(n, {}).get("message") == "session complete" for n in names)


def _level(level) -> int:
    return int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)


#: wall seconds a process may take to exit beyond its linger once the session is complete
EXIT_GRACE_S = 10.0


def _states(procs) -> str:
    return ", ".join(f"{t}: {'running' if q.poll() is None else 'exit ' + str(q.returncode)}" for t, q, _ in procs)


def _handles_sigusr1(pid: int) -> bool:
    """Whether the process catches SIGUSR1 yet (its default action would kill it)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signal.SIGUSR1 - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def _stacks(procs, work: Path, wait_s: float = 2.0) -> str:
    """The Python stacks of the session's processes still running, as text for an error message:
    ``SIGUSR1`` has faulthandler (registered by runner.run) print them to the process's log."""
    try:
        running = [(t, q, work / f"{t}.log") for t, q, _ in procs if q.poll() is None]
        start, asked = {}, set()
        for t, q, log in running:
            start[t] = log.stat().st_size
            if _handles_sigusr1(q.pid):
                q.send_signal(signal.SIGUSR1)
                asked.add(t)
        end = time.monotonic() + wait_s
        texts: dict = {}
        while True:                         # faulthandler writes from the signal handler, at once
            texts = {t: log.read_bytes()[start[t]:].decode(errors="replace") for t, q, log in running if t in asked}
            if time.monotonic() > end or all("File " in x and x.endswith("\n") for x in texts.values()):
                break
            time.sleep(0.05)
        return "\n".join(f"--- {t} (pid {q.pid}):\n" + (texts[t].strip() or "(none printed)" if t in asked
                                                        else "(still starting: no stack handler yet)")
                         for t, q, _ in running)
    except Exception as e:                  # never in the way of the error it decorates
        return f"(stacks unavailable: {e!r})"


def _warnings(procs, work: Path) -> list[str]:
    """Warning lines of the session's process logs (``tag: line``), which go with the directory."""
    out = []
    for t, _, _ in procs:
        try:
            text = (work / f"{t}.log").read_text(errors="replace")
        except OSError:
            continue
        out += [f"{t}: {line}" for line in text.splitlines() if line.startswith(("warning:", "[WARN]"))]
    return out


def run_session(scenario_ref: str, *, mode: str = "lockstep", layout: str = "nodes", bag: str | None = None,
                domain_id: int | None = None, timeout: float = 600.0, quiet: bool = False,
                overrides: dict | None = None, tmp_dir: str | None = None) -> dict:
    """Run the graph on a scenario; returns the JSON summary (raises :class:`SessionError`).

    ``tmp_dir``: where the session's working directory (process and ROS logs, the parameter file)
    goes; default the system's temporary directory. It is removed after a session that succeeded.

    ``domain_id``: use that ROS_DOMAIN_ID (locked like an allocated one); default: a free one.
    """
    import rclpy
    import yaml
    from aan_core import params as P
    from aan_core import scenario as S

    if layout not in LAYOUTS:
        raise SessionError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    sc = S.load(S.resolve(scenario_ref), overrides)
    expected_nodes = ["/" + n for n in P.ALL_CORE]
    ours = domain_id is None or domain_id not in _held_locks    # release only a lock taken here
    dom = allocate_domain(domain_id)
    procs: list = []
    ctx = None
    sup = None
    saved = {k: os.environ.get(k) for k in ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE")}
    work, keep_logs = None, True
    try:
        work = Path(tempfile.mkdtemp(prefix="rehab-session-", dir=tmp_dir))
        env = session_env(dom, str(work / "log"))
        params = work / "scenario.yaml"
        # The scenario as the nodes read it, with every value resolved (overrides included).
        tree = sc.to_param_file()
        tree["/**"]["ros__parameters"] |= {"graph.mode": mode, "graph.state_subscribers": 3 + (1 if bag else 0),
                                         "graph.observers": 1 + (1 if bag else 0), "graph.recorders": 1 if bag else 0}
        params.write_text(yaml.safe_dump(tree, sort_keys=True))
        ros_args = ["--ros-args", "--params-file", str(params)]

        def start(pkg, exe, extra, tag, more_ros=()):
            path = executable(pkg, exe)
            log = open(work / f"{tag}.log", "w")
            # Own process group, not own session: a terminal's Ctrl-C reaches only this runner (which
            # stops the graph, then the drained recorder), while the processes stay in the caller's
            # scheduler autogroup. One session each (setsid) gives every process its own autogroup,
            # and CFS then shares the cores between them as between users: measured, two processes
            # ran at 0.74 of the bare ring that way against 0.84 in one group.
            p = subprocess.Popen([path, *extra, *ros_args, *more_ros], env=env, stdin=subprocess.DEVNULL,
                                 stdout=log, stderr=subprocess.STDOUT, process_group=0,
                                 pass_fds=(domain_lock_fd(dom),))
            procs.append((tag, p, log))

        # the supervisor's own participant: same discovery range and profile as the processes
        for k in saved:
            os.environ[k] = env[k]
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=dom)
        sup = _Supervisor(ctx, with_recorder=bool(bag))
        if bag:
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            start("rehab_ros", "bag_recorder", [], "bag_recorder",
                  ("-p", f"output:={Path(bag).resolve()}", "-p", f"scenario_name:={sc.name}"))
        for k, (pkg, exe, extra) in enumerate(LAYOUTS[layout]):
            start(pkg, exe, extra, f"{exe}{k}")
        t0 = time.monotonic()
        shown = 0
        all_exited_at = complete_at = None
        # every result is in: a node then only lingers (graph.linger) until its messages are acknowledged
        exit_within = sc.values["graph.linger"] + EXIT_GRACE_S
        while True:
            sup.spin()
            while shown < len(sup.summaries):
                t = sup.summaries[shown]
                shown += 1
                if not quiet:
                    e = t["tracking_error"]
                    w = "-" if t["w"] is None else f"{t['w']:.3f}"
                    print(f"trial {t['index']}/{sc.trials}: w = {w}  q_e(T) = [{e[0]:.4f}, {e[1]:.4f}] rad  "
                          f"({time.monotonic() - t0:.1f} s)", flush=True)
            failed = [(tag, p) for tag, p, _ in procs if p.poll() not in (None, 0)]
            if failed:
                tag, p = failed[0]
                tail = (work / f"{tag}.log").read_text()[-2000:]
                raise SessionError(f"process {tag} exited with {p.returncode} ({_states(procs)}); its log "
                                   f"({work / (tag + '.log')}) ends:\n{tail}")
            complete = len(sup.summaries) >= sc.trials and sup.final(expected_nodes)
            graph = [(tag, p) for tag, p, _ in procs if tag != "bag_recorder"]
            if complete:
                complete_at = complete_at or time.monotonic()
            if all(p.poll() == 0 for _, p in graph):
                if complete:
                    break
                all_exited_at = all_exited_at or time.monotonic()
                if time.monotonic() - all_exited_at > 3.0:   # nothing more can come
                    missing = [n for n in expected_nodes if not sup.final([n])]
                    raise SessionError(f"the graph exited with {len(sup.summaries)}/{sc.trials} trial summaries "
                                       f"and without the end-of-session status of {missing or 'none'}; "
                                       f"logs in {work}")
            stuck = [tag for tag, p in graph if p.poll() is None]
            if complete_at and stuck and time.monotonic() - complete_at > exit_within:
                raise SessionError(f"{', '.join(stuck)} did not exit within {exit_within:.0f} s of the end of the "
                                   f"session ({_states(procs)}; logs in {work}); stacks:\n{_stacks(procs, work)}")
            if time.monotonic() - t0 > timeout:
                raise SessionError(f"session did not finish within {timeout} s ({_states(procs)}; "
                                   f"{len(sup.summaries)}/{sc.trials} trial summaries received; logs in {work}); "
                                   f"stacks:\n{_stacks(procs, work)}")
        ev = sup.events
        result = {"scenario": sc.name, "mode": mode, "layout": layout, "dt": sc.dt,
                  "trial_period": sc.trial_period, "domain_id": dom,
                  "wall_time_s": time.monotonic() - t0,
                  "startup_s": ev["start"][0] - t0 if "start" in ev else None,
                  "run_s": (ev["session_end"][0] - ev["start"][0] if "start" in ev and "session_end" in ev else None),
                  "session_end": ev.get("session_end", (None, {}))[1],
                  "trials": sorted(sup.summaries, key=lambda t: t["index"]),
                  "nodes": dict(sup.diagnostics)}
        if bag:
            rec = next(p for tag, p, _ in procs if tag == "bag_recorder")
            # let the recorder drain its queues before it is stopped (it may lag the graph)
            want = published_counts(sup.diagnostics)
            t_drain = last_change = time.monotonic()
            seen = None
            while any(sup.recorded.get(t, 0) < n for t, n in want.items()) and rec.poll() is None:
                sup.spin()
                if sup.recorded != seen:
                    seen, last_change = dict(sup.recorded), time.monotonic()
                elif time.monotonic() - last_change > 3.0 or time.monotonic() - t_drain > 120:
                    break           # it stopped moving: what is missing is lost (check_bag says what)
            result["recorder_drain_s"] = time.monotonic() - t_drain
            stop_process(procs, "bag_recorder")
            result["bag"] = bag
            result["bag_check"] = check_bag(bag, sup.diagnostics, strict=(mode == "lockstep"),
                                            nodes=expected_nodes)
        result["warnings"] = _warnings(procs, work)
        if result.get("bag_check", {"ok": True})["ok"]:
            keep_logs = False       # a failed session keeps them: its error names the directory
        else:
            result["logs"] = str(work)
        return result
    except SessionError as e:
        if work is not None and str(work) not in str(e):    # e.g. stopped by SIGTERM: say where the logs are
            raise SessionError(f"{e} (logs in {work})") from e
        raise
    finally:
        terminate([p for _, p, _ in procs])
        for _, _, log in procs:
            log.close()
        if sup is not None:
            from rehab_ros import runner
            try:
                runner.teardown(sup.executor, [sup.node], {"domain": dom})
            except Exception as e:      # the rest of this cleanup must still run
                print(f"warning: supervisor teardown: {e!r}", file=sys.stderr)
        if ctx is not None:
            ctx.try_shutdown()
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if ours:
            release_domain(dom)
        if work is not None and not keep_logs:
            shutil.rmtree(work, ignore_errors=True)


def terminate(procs, grace_s: float = 10.0) -> None:
    """SIGTERM every process still running, then SIGKILL any not gone within ``grace_s``."""
    live = [p for p in procs if p.poll() is None]
    for p in live:
        p.terminate()
    for p in live:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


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


def check_bag(path: str, diagnostics: dict, strict: bool = True, nodes=()) -> dict:
    """Compare, per graph topic, the messages the nodes say they sent with those in the bag.

    ``nodes``: the nodes whose counts must be known. ``strict`` (lockstep): any difference raises
    :class:`SessionError` naming the topics.
    """
    unknown = [n for n in nodes if "published" not in diagnostics.get(n, {})]
    if unknown:
        raise SessionError(f"cannot check {path}: no message counts from {unknown}")
    sent = published_counts(diagnostics)
    have = bag_counts(path)
    graph = sorted(sent)
    diff = {t: {"published": sent[t], "recorded": have.get(t, 0)} for t in graph if sent[t] != have.get(t, 0)}
    if strict and diff:
        raise SessionError(f"the bag {path} does not hold every message published: {diff}")
    return {"ok": not diff, "topics": {t: have.get(t, 0) for t in graph}, "differences": diff,
            "extra_topics": {t: n for t, n in have.items() if t not in sent}}


def stop_on_sigterm() -> None:
    """Make SIGTERM raise :class:`SessionError` in the main thread (as Ctrl-C raises
    KeyboardInterrupt), so that a session that is told to stop still stops its processes: by
    default SIGTERM ends Python at once and leaves them running. For the command-line entry points."""
    def stop(signum, frame):
        raise SessionError("stopped by SIGTERM")
    signal.signal(signal.SIGTERM, stop)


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
    stop_on_sigterm()
    try:
        res = run_session(a.scenario, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id,
                          timeout=a.timeout, overrides=cli.parse_overrides(a.set))
    except (SessionError, S.ScenarioError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(report.table(res))
    if res.get("session_end"):
        print("plant:", json.dumps(res["session_end"]))
    for w in res.get("warnings", []):
        print(f"warning from {w}", file=sys.stderr)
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
