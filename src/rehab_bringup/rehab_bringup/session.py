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
import re
import shutil
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path

import rclpy
import yaml
from ament_index_python.packages import get_package_share_directory

from aan_core import cli, report
from aan_core import params as P
from aan_core import scenario as S
from rehab_bag.check import BagCheckError, check_bag, published_counts
from rehab_bag.mcap_bag import namespace_key
from rehab_runtime import domains, runner, topics, trust
from rehab_runtime.base import SESSION_COMPLETE, STOPPED_EARLY
from rehab_runtime.domains import DomainError
from rehab_runtime.teardown import teardown

from . import hosts as two_hosts
from .errors import GraphFault, SessionError, VerdictError
from .lifecycle import LifecycleManager
from .processes import Processes, clean_stale_shm, executable, fifo_priority_error
from .supervisor import SessionSupervisor

__all__ = ["LAYOUTS", "SessionError", "run_session", "run_robots", "parse_robots", "session_env", "fastdds_profile",
           "main"]

LAYOUTS = {
    # one process per node (default)
    "nodes": [("robot_sim_node", "robot_sim_node", []), ("aan_controller", "force_observer", []),
              ("aan_controller", "aan_controller", []), ("patient_emulator", "patient_emulator", [])],
    # robot side and control side, as a deployment composes them
    "sides": [("rehab_bringup", "graph", ["--nodes", "robot_sim,patient_emulator"]),
              ("rehab_bringup", "graph", ["--nodes", "force_observer,aan_controller"])],
    # everything in one process
    "single": [("rehab_bringup", "graph", ["--nodes", "robot_sim,force_observer,aan_controller,patient_emulator"])],
}
RECORDER = ("rehab_bag", "bag_recorder")
RECORDER_TAG = "bag_recorder"
VIEW = ("rehab_bag", "live_view")
VIEW_TAG = "live_view"
#: the session's own processes beside the graph
AUX_TAGS = (RECORDER_TAG, VIEW_TAG)
#: s the live view may take to listen
VIEW_START_S = 30.0

#: the environment that shapes a participant (the session's own takes the graph's)
PARTICIPANT_ENV = ("ROS_AUTOMATIC_DISCOVERY_RANGE", "FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_STATIC_PEERS",
                   "ROS_DISCOVERY_SERVER", "FASTDDS_BUILTIN_TRANSPORTS")
#: wall seconds a process may take to exit beyond its linger once the session is complete
EXIT_GRACE_S = 10.0
#: wall seconds the graph may have exited without every result before the session gives up
EXITED_WITHOUT_RESULTS_S = 3.0
#: wall seconds the recorder's counts may stand still (and in all) while it drains its queues
DRAIN_STILL_S, DRAIN_MAX_S = 3.0, 120.0
#: s the rest of the graph runs on in its safe state after a process of it ended early (recorded)
FAULT_HOLD_S = 2.0
#: s beyond the session's own bounds after which the real-time guard demotes a graph the runner could not stop
GUARD_GRACE_S = 60.0
#: s the graph's processes may take to offer their lifecycle services, and each node to answer a transition
BRING_UP_S = 120.0


def fastdds_profile() -> str:
    """The graph's Fast DDS timing profile (share/rehab_bringup/config/fastdds.xml): 50 ms heartbeats,
    so a node's end-of-session linger takes milliseconds, not the default 3 s heartbeat period."""
    return str(Path(get_package_share_directory("rehab_bringup")) / "config" / "fastdds.xml")


def session_env(domain_id: int, log_dir: str | None = None) -> dict:
    """The environment of a session's processes: its domain, LOCALHOST discovery unless the caller
    chose otherwise, the graph's Fast DDS profile, single-threaded BLAS."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE", fastdds_profile())
    # 2x2 models gain nothing from BLAS threads, but a worker that scipy's observer design woke
    # spins on at the start of a run, on a core the graph needs (README: the ROS-native path)
    env.setdefault("OPENBLAS_NUM_THREADS", "1")
    if log_dir:
        env["ROS_LOG_DIR"] = log_dir
    env[runner.PARENT_ENV] = str(os.getpid())      # they stop when this process dies, however it dies
    return env


def parameter_file(sc, mode: str, recorded: bool, path: Path) -> Path:
    """Write the scenario as the nodes read it, every value resolved (overrides included), with the
    session's runtime settings: who must be subscribed before the plant starts, and that the nodes
    wait for the session's lifecycle manager."""
    tree = sc.to_param_file()
    tree["/**"]["ros__parameters"] |= {"graph.mode": mode, "graph.autostart": False,
                                     "graph.state_subscribers": 3 + int(recorded),
                                     "graph.observers": 1 + int(recorded), "graph.recorders": int(recorded)}
    path.write_text(yaml.safe_dump(tree, sort_keys=True))
    return path


def _print_trial(t: dict, trials: int, elapsed_s: float, robot: str = "") -> None:
    e = t["tracking_error"]
    w = "-" if t["w"] is None else f"{t['w']:.3f}"
    # one write: several robots' threads print at once
    sys.stdout.write(f"{robot + ': ' if robot else ''}trial {t['index']}/{trials}: w = {w}  q_e(T) = "
                     f"[{e[0]:.4f}, {e[1]:.4f}] rad  ({elapsed_s:.1f} s)\n")
    sys.stdout.flush()


def strangers(foreign: dict) -> str:
    """``{topic: [node, ...]}`` of publishers outside the graph, in words."""
    return "; ".join(f"{t} from {', '.join(names)}" for t, names in sorted(foreign.items()))


def _refuse_intruders(sup) -> None:
    """:class:`SessionError` if a publisher beyond the graph's own reaches the supervisor's own
    subscriptions: its summaries, events or counts would pass for the graph's."""
    if sup.intruders:
        raise SessionError("a publisher outside the graph reaches the session's own subscriptions, inside the "
                           "graph's partition: " + "; ".join(f"{t} ({n} beyond the graph's own)" for t, n in
                                                             sorted(sup.intruders.items()))
                           + f" ({strangers(sup.foreign) or 'not named by the graph API yet'})")


def _wait_for_the_graph(sc, sup, spin, procs: Processes, nodes: list, timeout: float, quiet: bool,
                        t0: float, strict: bool = False, robot: str = "", tick=None) -> None:
    """Spin the supervisor until every trial summary and every node's final status is in and the
    graph's processes have exited; :class:`SessionError` naming the cause otherwise (``strict``:
    also as soon as a publisher outside the graph shows up on a graph topic)."""
    shown = 0
    all_exited_at = complete_at = early_at = None
    # every result is in: a node then only lingers (graph.linger) until its messages are acknowledged
    exit_within = sc.values["graph.linger"] + EXIT_GRACE_S
    graph = procs.tags(exclude=AUX_TAGS)
    while True:
        spin()
        procs.raise_if_starved()
        if tick is not None:
            tick()
        while shown < len(sup.summaries):
            if not quiet:
                _print_trial(sup.summaries[shown], sc.trials, time.monotonic() - t0, robot)
            shown += 1
        if sup.conflicts:
            raise SessionError(f"two different summaries of trial {sup.conflicts[0]} arrived: more than the graph's "
                               f"controller publishes trial_summary ({strangers(sup.foreign) or 'no stranger seen'})")
        _refuse_intruders(sup)
        if strict and sup.foreign:
            raise SessionError(f"a publisher outside the graph (--strict): {strangers(sup.foreign)}")
        complete = len(sup.summaries) >= sc.trials and sup.final(nodes)
        if complete:
            complete_at = complete_at or time.monotonic()
        failed = procs.failed(exclude=(VIEW_TAG,))      # a viewer's process is not the graph's
        early = None if complete else next((t for t in graph if procs.get(t).poll() == 0), None)
        if early is not None:
            early_at = early_at or time.monotonic()
        # a node that said it stops before the end (a signal, a shutdown) is a fault at once, not 3 s after its exit
        quitting = not complete and any(STOPPED_EARLY in sup.diagnostics.get(n, {}).get("message", "") for n in nodes)
        if (failed or quitting or (early is not None and time.monotonic() - early_at > EXITED_WITHOUT_RESULTS_S)) \
                and not all(procs.get(t).poll() == 0 for t in graph):
            sup.e_stop(f"process {failed[0]} exited with {failed[1].returncode}" if failed else
                       node_words(sup, nodes).rstrip("; ") or f"process {early} exited before the session's end")
            tag = _cause(sup, spin, procs, graph, quitting)
            p = procs.get(tag) if tag else None
            how = ("did not exit" if p is None else f"exited with {p.returncode}" if p.returncode
                   else "exited before the session's end")
            hold_safe_state(sup, spin, FAULT_HOLD_S)        # whatever it was, the rest of the graph holds
            said = node_words(sup, nodes)
            if sup.foreign:     # named by now, where a node that failed at its first match could not yet
                said += f"publishers outside the graph: {strangers(sup.foreign)}; "
            if tag is None:
                raise GraphFault(f"{said}a node stopped before the session's end and its process {how} "
                                 f"({procs.states()}; logs in {procs.work})")
            raise GraphFault(f"{said}process {tag} {how} ({procs.states()}); its log "
                             f"({procs.log_path(tag)}) ends:\n{procs.tail(tag)}")
        if all(procs.get(t).poll() == 0 for t in graph):
            if complete:
                return
            all_exited_at = all_exited_at or time.monotonic()
            if time.monotonic() - all_exited_at > EXITED_WITHOUT_RESULTS_S:   # nothing more can come
                missing = [n for n in nodes if not sup.final([n])]
                raise SessionError(f"the graph exited with {len(sup.summaries)}/{sc.trials} trial summaries "
                                   f"and without the end-of-session status of {missing or 'none'}; "
                                   f"logs in {procs.work}")
        stuck = [t for t in graph if procs.get(t).poll() is None]
        if complete_at and stuck and time.monotonic() - complete_at > exit_within:
            raise SessionError(f"{', '.join(stuck)} did not exit within {exit_within:.0f} s of the end of the "
                               f"session ({procs.states()}; logs in {procs.work}); stacks:\n{procs.stacks()}")
        if time.monotonic() - t0 > timeout:
            raise SessionError(f"session did not finish within {timeout} s ({procs.states()}; "
                               f"{len(sup.summaries)}/{sc.trials} trial summaries received; logs in {procs.work}); "
                               f"stacks:\n{procs.stacks()}")


def _cause(sup, spin, procs, graph, quitting: bool) -> str | None:
    """The process whose loss is the fault: when a node said it stops before the end, the process
    that then exits 0 (a neighbour it takes with it may fail first: a controller that fails on the
    plant's stop); otherwise the first that failed, or one that exited 0 early. Waits at most
    ``EXITED_WITHOUT_RESULTS_S`` for it; None if none exited."""
    give_up = time.monotonic() + EXITED_WITHOUT_RESULTS_S
    while True:
        early = next((t for t in graph if procs.get(t).poll() == 0), None)
        failed = procs.failed()
        if early is not None and (quitting or failed is None):
            return early
        if time.monotonic() > give_up or (failed is not None and not quitting):
            return failed[0] if failed else early
        spin()


def hold_safe_state(sup, spin, seconds: float) -> None:
    """After a process of the graph ended early (and the session's e-stop): the others go on in their
    safe state (the plant in its protective stop) for ``seconds``, recorded, so the bag shows the
    stop; spinning the supervisor."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin()


def node_words(sup, nodes) -> str:
    """What the nodes' last diagnostics say of an error or an early stop, as words for an error."""
    said = [f"{n}: {d['message']}" for n in nodes if (d := sup.diagnostics.get(n))
            and d.get("message") not in (None, "", SESSION_COMPLETE)]
    return ("; ".join(said) + "; ") if said else ""


def realtime_verdict(sc, res: dict, ns: str = "") -> dict:
    """The verdict of a real-time session on its figures: ``{"ok", "reasons", ...figures}``. It fails
    when the plant missed more than ``graph.max_missed_fraction`` of its trials' deadlines, any
    step of a trial went stale, a protective stop engaged anywhere, or a node fell silent (its
    periodic diagnostics paused for more than ``supervisor.SILENT_S``); ``ns``: the robot's namespace."""
    plant = res["nodes"].get(f"{ns}/{P.PLANT}", {})
    limit = sc.values["graph.max_missed_fraction"]
    reasons = []
    frac = plant.get("missed_fraction")
    if frac is None:
        reasons.append("the plant reported no real-time figures")
    elif frac > limit:
        reasons.append(f"{frac:.1%} of the trials' deadlines missed ({plant.get('missed')} of "
                       f"{plant.get('trial_steps')} steps; graph.max_missed_fraction = {limit:.1%})")
    if plant.get("stale_steps"):
        reasons.append(f"{plant['stale_steps']} stale step(s) in the trials (graph.command_timeout)")
    stops = {n: d.get("protective_stop_reason") or "engaged" for n, d in res["nodes"].items() if d.get("protective_stops")}
    if stops:
        reasons.append("protective stop: " + "; ".join(f"{n}: {r}" for n, r in stops.items()))
    for n, gap in sorted(res.get("silent_nodes", {}).items()):
        reasons.append(f"{n} was silent for {gap:.1f} s (no periodic diagnostics: its process stalled or stopped)")
    return {"ok": not reasons, "reasons": reasons, "missed_fraction": frac, "max_missed_fraction": limit,
            "stale_steps": plant.get("stale_steps"), "protective_stops": sorted(stops),
            "latency_ms_p99": plant.get("latency_ms_p99")}


def way_down_counts(log: list) -> dict:
    """``{topic: messages}`` of the nodes' ``~/transition_event`` for the deactivations in the lifecycle
    manager's ``log``: rcl_lifecycle publishes two per transition carried out (into its intermediate state,
    then into its goal). No counted publisher sends them, so a drain that waits for the way down to be in
    the bag needs these (the bring-up's may precede a namespaced node's discovery: not counted)."""
    out: dict = {}
    for t in log:
        if t["ok"] and t["transition"] == "deactivate":
            topic = f"{t['node']}/transition_event"
            out[topic] = out.get(topic, 0) + 2
    return out


def _drain_recorder(sup, spin, procs, manager=None) -> float:
    """Let the recorder catch up with the graph (it may lag) before it is stopped: until it has
    written every message the nodes report (and the way down ``manager`` carried out), or its counts
    stand still; returns the seconds taken (what is missing then is lost, and the bag check says what)."""
    want = published_counts(sup.diagnostics) | (way_down_counts(manager.log) if manager is not None else {})
    return drain(want, lambda: sup.recorded, spin, procs)


def drain(want: dict, recorded, spin, procs) -> float:
    """Spin until the recorder (``procs``' RECORDER_TAG) reports ``recorded()`` ≥ ``want`` (``{topic:
    messages}``) on every topic, or its counts stand still for DRAIN_STILL_S (DRAIN_MAX_S in all;
    with ``want`` empty, until they stand still); returns the seconds taken."""
    t_drain = last_change = time.monotonic()
    seen = None
    recorder = procs.get(RECORDER_TAG)
    while (not want or any(recorded().get(t, 0) < n for t, n in want.items())) and recorder.poll() is None:
        spin()
        procs.raise_if_starved()
        if recorded() != seen:
            seen, last_change = dict(recorded()), time.monotonic()
        elif time.monotonic() - last_change > DRAIN_STILL_S or time.monotonic() - t_drain > DRAIN_MAX_S:
            break
    return time.monotonic() - t_drain


def _stop_graph_then_recorder(sup, spin, procs, recorded: bool, manager=None) -> None:
    """Stop the graph's processes (SIGTERM: each node's stop, then silence), then, ``recorded``, the
    recorder once it has caught up with them: the bag holds their way down."""
    procs.terminate(exclude=AUX_TAGS)
    if recorded:
        _drain_recorder(sup, spin, procs, manager)
        procs.stop(RECORDER_TAG)


def _scenario_of(scenario_ref: str, overrides: dict | None, ns: str):
    """The scenario and the graph's node names in namespace ``ns``; :class:`SessionError` if the
    scenario file has a section that reaches none of them (it would be applied to nothing)."""
    scenario_file = S.resolve(scenario_ref)
    sc = S.load(scenario_file, overrides)
    nodes = [f"{ns}/{n}" for n in P.ALL_CORE]
    if stray := S.sections_reaching_no_node(S.sections_of(scenario_file), nodes):
        raise SessionError(f"{scenario_ref}: section {stray[0]!r} reaches no node of the graph ({', '.join(nodes)}); "
                           f"its parameters would not be applied (a node in any namespace: '/**/<node>')")
    return sc, nodes


def _take_domain(domain_id: int | None, priority: int | None, announce: bool, warn: bool = True):
    """Check ``priority``, take the domain (``domain_id`` or a free one) and read the graph's
    partition from the Fast DDS profile: ``(domain, taken here, profile, partition)``. ``announce``:
    print the line a user needs to attach; ``warn``: say so when the profile gives no partition."""
    if priority is not None:
        why = fifo_priority_error(priority)
        if why:
            raise SessionError(f"--priority {priority}: {why}")
    ours = domain_id is None or not domains.holds(domain_id)    # release only a lock taken here
    try:
        dom = domains.allocate_domain(domain_id)
    except DomainError as e:
        raise SessionError(str(e)) from None
    profile = os.environ.get("FASTRTPS_DEFAULT_PROFILES_FILE") or fastdds_profile()
    try:
        partition = trust.partition_of(profile)
    except ValueError as e:
        if ours:
            domains.release_domain(dom)
        raise SessionError(str(e)) from None
    if partition is None and warn:
        print(f"warning: the Fast DDS profile {profile} puts the graph in no partition of its own: any ROS 2 "
              f"process on domain {dom} reaches it (README: trust on the graph)", file=sys.stderr)
    if announce:            # what a user needs to watch the graph with tools of their own
        print(f"domain {dom}: to attach, export ROS_DOMAIN_ID={dom} ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST "
              f"FASTRTPS_DEFAULT_PROFILES_FILE={profile}", flush=True)
    return dom, ours, profile, partition


def _use_env(env: dict) -> None:
    """This process's participant takes the graph's environment: each of :data:`PARTICIPANT_ENV` as
    ``env`` has it, or unset (:func:`_give_back` puts them back)."""
    for k in PARTICIPANT_ENV:
        if k in env:
            os.environ[k] = env[k]
        else:
            os.environ.pop(k, None)


def _give_back(saved: dict, domain: int | None, work: Path | None) -> None:
    """A session's last step: the environment as it was (``saved``: name → value or None), the domain
    lock released (``domain``: one taken here), the working directory removed (``work``: one that
    succeeded)."""
    for k, v in saved.items():
        if v is None:
            os.environ.pop(k, None)
        else:
            os.environ[k] = v
    if domain is not None:
        domains.release_domain(domain)
    if work is not None:
        shutil.rmtree(work, ignore_errors=True)


def _view_url(procs) -> tuple[str | None, str | None]:
    """``(URL, None)`` once the live view's log names its URL; ``(None, why)`` if it exited first;
    ``(None, None)`` meanwhile."""
    if m := re.search(r"live view on (ws://\S+)", procs.log_path(VIEW_TAG).read_text(errors="replace")):
        return m.group(1), None
    if procs.get(VIEW_TAG).poll() is not None:
        return None, f"it exited with {procs.get(VIEW_TAG).returncode}: {procs.tail(VIEW_TAG, 300).strip()}"
    return None, None


def run_session(scenario_ref: str, *, mode: str = "lockstep", layout: str = "nodes", bag: str | None = None,
                domain_id: int | None = None, timeout: float = 600.0, quiet: bool = False,
                overrides: dict | None = None, tmp_dir: str | None = None, strict: bool = False,
                priority: int | None = None, namespace: str = "/", recorder_status: str | None = None,
                stop=None, hosts: str | None = None, report: dict | None = None, view: int | None = None) -> dict:
    """Run the graph on a scenario; returns the JSON summary (raises :class:`SessionError`).

    ``tmp_dir``: where the session's working directory (process and ROS logs, the parameter file)
    goes; default the system's temporary directory. It is removed after a session that succeeded.

    ``domain_id``: use that ROS_DOMAIN_ID (locked like an allocated one); default: a free one.
    ``strict``: a publisher outside the graph on a graph topic ends the session (otherwise it is named
    in ``foreign_publishers`` and the warnings).
    ``priority``: run the graph's processes and the recorder SCHED_FIFO at this priority (real time:
    they then outrank everything else on the machine; all at one priority, because a participant
    starved by the others stalls them in turn).

    ``namespace``: the robot's (``/finger1``): every node of the graph runs in it, with its topics,
    its clock and the session's own supervisor. ``recorder_status``: the graph is recorded by a
    recorder the caller runs (:func:`run_robots`: one bag for several robots), whose status topic
    this is; ``bag`` is then None, and the caller checks the bag. ``stop``: a ``threading.Event``
    that, once set, stops the session as a signal would (its graph taken down the safe way).
    ``report``: a dict that gets ``"nodes"``, each node's last diagnostics, however the session ended
    (what they said they sent, for the caller's recorder to wait for).
    ``view``: also serve the graph live to Foxglove on this port (``live_view``; 0: any free one);
    the JSON's ``"view"`` is its URL.

    ``hosts``: the graph split over two hosts (:mod:`rehab_bringup.hosts`: two network namespaces and
    a veth link; the two-process layout, the robot side on one, the control side, the recorder and
    this session's participant on the other), discovering with this (``multicast``, ``peers``,
    ``server``); the JSON's ``"hosts"`` says what crossed the link.
    """
    if layout not in LAYOUTS:
        raise SessionError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    ns = namespace_key(namespace)
    sc, nodes = _scenario_of(scenario_ref, overrides, ns)
    recorded = bool(bag) or recorder_status is not None
    if hosts is not None:
        if layout != "sides":
            raise SessionError(f"--hosts runs the two-process layout (sides: the robot side on one host, the "
                               f"control side on the other), not {layout!r}")
        if why := two_hosts.unavailable():
            raise SessionError(f"--hosts: two hosts cannot be made here: {why}")
    dom, ours, profile, partition = _take_domain(domain_id, priority, announce=not quiet and stop is None
                                                 and hosts is None, warn=stop is None)
    procs = ctx = sup = executor = manager = net = None
    ended = False                 # the graph ended its session (or a fault took it down): nothing to deactivate
    saved = {k: os.environ.get(k) for k in PARTICIPANT_ENV}
    work, keep_logs = None, True
    try:
        work = Path(tempfile.mkdtemp(prefix="rehab-session-", dir=tmp_dir))
        env = session_env(dom, str(work / "log"))
        ros_args = ["--ros-args", "--params-file", str(parameter_file(sc, mode, recorded, work / "scenario.yaml"))]
        if ns:
            ros_args += ["-r", f"__ns:={ns}"]
        if stop is None:                # a caller of several robots has cleaned up once for all
            clean_stale_shm()
        # a graph at real-time priority is demoted by a guard above it if it outlives every bound here
        procs = Processes(work, env, keep_fds=(domains.domain_lock_fd(dom),), priority=priority,
                          deadline_s=timeout + DRAIN_MAX_S + GUARD_GRACE_S)
        side_env = {side: env for side in two_hosts.SIDES}
        if hosts is not None:
            net = two_hosts.TwoHosts(hosts)
            net.up(work)
            side_env = {side: net.env(side, env) for side in two_hosts.SIDES}
            net.enter("control")        # the session's own participant on the control side's host
            if not quiet:
                c = side_env["control"]
                print(f"domain {dom} on two hosts ({hosts} discovery): to attach on the control side, ip netns exec "
                      f"{net.ns['control']} env ROS_DOMAIN_ID={dom} " + " ".join(
                          f"{k}={c[k]}" for k in PARTICIPANT_ENV if k in c) + " <command>", flush=True)
        _use_env(side_env["control"])     # the supervisor's own participant: as the processes'
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=dom)
        sup = SessionSupervisor(trials=sc.trials, with_recorder=recorded, periodic=(mode == "realtime"),
                                mode=mode, recorder_status=recorder_status, namespace=ns or "/", context=ctx)
        executor = runner.make_executor(ctx)
        executor.add_node(sup)

        stopped = []

        def spin():
            if stop is not None and stop.is_set() and not stopped:     # once: the way down spins too
                stopped.append(True)
                raise SessionError("stopped with the other robots")
            executor.spin_once(timeout_sec=0.05)

        if bag:
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            # at the graph's priority too: a starved participant stalls the graph (README: real-time priority)
            procs.start(*RECORDER, [*ros_args, "-p", f"output:={Path(bag).resolve()}",
                                    "-p", f"scenario_name:={sc.name}"], RECORDER_TAG, realtime=True,
                        prefix=net.prefix("control") if net else (), env=side_env["control"])
        viewing = {}

        def view_tick():
            """The live view, started once the graph's trials have started (no condition of the graph's
            start or end counts it: a viewer's process is not the experiment's, and never holds it);
            its URL printed once it listens. Called on every turn of the session's loop."""
            if "started" not in viewing and "start" in sup.events:
                # lockstep: the session's clock is the plant's simulated one, the view's server time too
                sim = ["-p", "use_sim_time:=true", *(["-r", f"/clock:={ns}/clock"] if ns else [])] \
                    if mode == "lockstep" else []
                procs.start(*VIEW, [*ros_args, "-p", f"port:={view}", *sim], VIEW_TAG)
                viewing["started"] = time.monotonic()
            elif "started" in viewing and "url" not in viewing and "gone" not in viewing:
                url, why = _view_url(procs)
                if url:
                    viewing["url"] = url
                    if not quiet:
                        print(f"live view: {url} (Foxglove: Open connection, Foxglove WebSocket)", flush=True)
                elif why or time.monotonic() - viewing["started"] > VIEW_START_S:
                    viewing["gone"] = why or f"it did not listen within {VIEW_START_S:g} s"
                    print(f"warning: no live view: {viewing['gone']}", file=sys.stderr)

        for k, (pkg, exe, extra) in enumerate(LAYOUTS[layout]):
            side = two_hosts.SIDES[k] if net else None     # sides: the robot's process first, then the control's
            procs.start(pkg, exe, [*extra, *ros_args], f"{exe}{k}", realtime=True,
                        prefix=net.prefix(side) if net else (), env=side_env[side] if net else None)
        t0 = time.monotonic()

        def lost():
            procs.raise_if_starved()
            _refuse_intruders(sup)
            if net is not None:
                net.check()
            if failed := procs.failed(exclude=(VIEW_TAG,)):
                tag, p = failed
                raise SessionError(f"process {tag} exited with {p.returncode} while the graph was brought up; its "
                                   f"log ({procs.log_path(tag)}) ends:\n{procs.tail(tag)}")
        manager = LifecycleManager(sup, spin, lost, namespace=ns or "/")
        try:
            manager.bring_up(min(BRING_UP_S, timeout))
        except SessionError as e:
            if time.monotonic() - t0 < timeout:
                raise
            raise SessionError(f"session did not finish within {timeout} s: {e}") from None
        if mode == "realtime":
            sup.expect_periodic(nodes)
        try:
            _wait_for_the_graph(sc, sup, spin, procs, nodes, timeout, quiet, t0, strict, ns.lstrip("/"),
                                tick=view_tick if view is not None else None)
            ended = True
        except GraphFault as e:
            ended = True
            _stop_graph_then_recorder(sup, spin, procs, bool(bag))
            if bag:
                raise GraphFault(f"{e}\nthe bag, up to the fault and the stop: {bag}") from None
            raise
        ev = sup.events
        result = {"scenario": sc.name, "namespace": ns or "/", "mode": mode, "layout": layout, "dt": sc.dt,
                  "trial_period": sc.trial_period, "changed_from_preset": sc.changed_from_preset(), "domain_id": dom,
                  "partition": partition,
                  "wall_time_s": time.monotonic() - t0,
                  "startup_s": ev["start"][0] - t0 if "start" in ev else None,
                  "run_s": (ev["session_end"][0] - ev["start"][0] if "start" in ev and "session_end" in ev else None),
                  "session_end": ev.get("session_end", (None, {}))[1],
                  "trials": sorted(sup.summaries, key=lambda t: t["index"]),
                  "nodes": dict(sup.diagnostics), "foreign_publishers": dict(sup.foreign),
                  "rejected_by_supervisor": dict(sup.rejected), "lifecycle": list(manager.log)}
        if mode == "realtime":
            result["silent_nodes"] = dict(sup.silent)
        if net is not None:         # what crossed the link: the graph's traffic, not shared memory
            result["hosts"] = {"discovery": hosts, "namespaces": dict(net.ns), "addresses": dict(two_hosts.ADDRESS),
                               "link": net.link_bytes()}
        result["unheard_publishers"] = dict(sup.unheard)
        if bag:
            result["recorder_drain_s"] = _drain_recorder(sup, spin, procs)
            procs.stop(RECORDER_TAG)
        if "started" in viewing:    # after the recorder: the view cannot cut the bag short
            result["view"] = viewing.get("url") or f"none: {viewing.get('gone', 'it did not listen')}"
            if (code := procs.get(VIEW_TAG).poll()) is not None and "gone" not in viewing:
                result["view_exit"] = code
                print(f"warning: the live view exited with {code} during the session ({procs.tail(VIEW_TAG, 300)})",
                      file=sys.stderr)
            try:
                procs.stop(VIEW_TAG)
            except SessionError as e:
                print(f"warning: stopping the live view: {e}", file=sys.stderr)
        if priority is not None:    # nothing runs at real-time priority now: the guard's largest figures
            result["realtime_guard"] = procs.close_guard()
            if result["realtime_guard"]["verdict"]:
                raise SessionError(f"{result['realtime_guard']['verdict']}, and the session failed (logs in {work})")
        if bag:
            result["bag"] = bag
            try:
                result["bag_check"] = check_bag(bag, sup.diagnostics, strict=(mode == "lockstep"), nodes=nodes)
            except BagCheckError as e:
                raise SessionError(str(e)) from None
        result["warnings"] = procs.warnings()
        if mode == "realtime":
            result["verdict"] = realtime_verdict(sc, result, ns)
        if result.get("bag_check", {"ok": True})["ok"] and result.get("verdict", {"ok": True})["ok"]:
            keep_logs = False       # a failed session keeps them: its error names the directory
        else:
            result["logs"] = str(work)
        if not result.get("verdict", {"ok": True})["ok"]:
            raise VerdictError("real-time verdict: " + "; ".join(result["verdict"]["reasons"]), result)
        held = {n: d.get("protective_stop_reason") or "e-stop" for n, d in result["nodes"].items()
                if d.get("protective_stops") or d.get("e_stops")}
        if held:            # lockstep: a stop or an e-stop engaged, the trials are not the experiment's
            raise SessionError("an e-stop or protective stop engaged during the session (" + "; ".join(
                f"{n}: {r}" for n, r in held.items()) + f"): its trials are not the scenario's (logs in {work})")
        return result
    except VerdictError:
        raise                   # its summary names the logs ("logs")
    except SessionError as e:
        if work is not None and str(work) not in str(e):    # e.g. stopped by SIGTERM: say where the logs are
            raise type(e)(f"{e} (logs in {work})") from e
        raise
    finally:
        said = f"{ns.lstrip('/')}: " if ns else ""          # a robot of several: which one
        try:
            try:
                if manager is not None and not ended:   # stopped (Ctrl-C, SIGTERM, an error): the graph's safe way down
                    for why in manager.take_down():
                        print(f"warning: {said}{why}", file=sys.stderr)
                    if bag:               # the recording ends after the graph: it holds the way down
                        _stop_graph_then_recorder(sup, spin, procs, True, manager)
            except Exception as e:
                print(f"warning: {said}deactivating the graph: {e!r}", file=sys.stderr)
            finally:
                if procs is not None:
                    procs.close()
            if sup is not None:
                try:
                    # every process of the session has ended: their departures are in before ours goes
                    teardown(executor, [sup], {"domain": dom}, alone_within=5.0)
                except Exception as e:      # the rest of this cleanup must still run
                    print(f"warning: {said}supervisor teardown: {e!r}", file=sys.stderr)
                if report is not None:      # what the nodes said they sent, however the session ended
                    report["nodes"] = dict(sup.diagnostics)
                    report["way_down"] = way_down_counts(manager.log) if manager is not None else {}
            if ctx is not None:
                ctx.try_shutdown()
        finally:                    # whatever failed above (a second Ctrl-C included)
            if net is not None:
                net.down()          # back home, the namespaces and their link removed
            _give_back(saved, dom if ours else None, None if keep_logs else work)


ROBOT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


def parse_robots(specs: list[str]) -> list[tuple[str, str]]:
    """``--robot NAME=SCENARIO`` values as ``[(name, scenario)]``: each name a ROS namespace token
    (a letter, then letters, digits, '_'), none twice; :class:`SessionError` naming a bad one."""
    robots = []
    for spec in specs:
        name, eq, ref = spec.partition("=")
        if not eq or not ref:
            raise SessionError(f"--robot {spec!r}: give NAME=SCENARIO, e.g. --robot finger1=paper-3.1a")
        if not ROBOT_NAME.fullmatch(name):
            raise SessionError(f"--robot {spec!r}: {name!r} is not a namespace name (a letter, then letters, "
                               f"digits or '_')")
        if name in (n for n, _ in robots):
            raise SessionError(f"--robot {spec!r}: robot {name!r} is given twice")
        robots.append((name, ref))
    return robots


def run_robots(robots: list[tuple[str, str]], *, mode: str = "lockstep", layout: str = "nodes",
               bag: str | None = None, domain_id: int | None = None, timeout: float = 600.0, quiet: bool = False,
               overrides: dict | None = None, tmp_dir: str | None = None, strict: bool = False,
               priority: int | None = None) -> dict:
    """Several robots on one domain, each its own graph in its namespace (``robots``: ``[(name,
    scenario)]``), run at once: one :func:`run_session` per robot, in a thread of its own, and one
    recorder in the root namespace for all of them (``bag``). ``overrides`` apply to every robot.

    Returns ``{"robots": {name: its session's summary}, "errors": {name: why}, "bag_check": {name:
    its check}, ...}``: a robot's fault ends that robot's session only (the others run on; a clinic's
    second patient is not stopped by the first one's robot), and is named in ``errors``. Ctrl-C,
    SIGTERM or the recorder's loss stop every robot's graph the safe way and are named in
    ``"stopped"``; the bag then holds their way down. :class:`SessionError` only for what stops all
    of them before they run (a bad scenario, no domain).
    """
    if layout not in LAYOUTS:
        raise SessionError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")
    if not robots:
        raise SessionError("no robot given")
    scenarios = {}
    for name, ref in robots:        # every robot's scenario is checked before any graph starts
        try:
            scenarios[name] = _scenario_of(ref, overrides, namespace_key(name))[0]
        except (SessionError, S.ScenarioError) as e:
            raise SessionError(f"robot {name}: {e}") from None
    dom, ours, profile, partition = _take_domain(domain_id, priority, announce=not quiet)
    saved = {k: os.environ.get(k) for k in PARTICIPANT_ENV}
    procs = ctx = watch = executor = work = None
    stop = threading.Event()
    threads, results, errors, reports = {}, {}, {}, {}
    keep_logs, stopped = True, None         # stopped: why every robot was stopped (a signal, the recorder lost)
    try:
        try:
            work = Path(tempfile.mkdtemp(prefix="rehab-robots-", dir=tmp_dir))
        except OSError as e:
            raise SessionError(f"no working directory for the session: {e}") from None
        env = session_env(dom, str(work / "log"))
        _use_env(env)       # the robots' sessions and the recorder's watcher share it
        clean_stale_shm()
        procs = Processes(work, env, keep_fds=(domains.domain_lock_fd(dom),), priority=priority,
                          deadline_s=timeout + DRAIN_MAX_S + GUARD_GRACE_S)
        ctx = rclpy.Context()
        rclpy.init(context=ctx, domain_id=dom)
        # the recorder's counts, heard in the root namespace (the recorder's own)
        watch = SessionSupervisor(trials=1, with_recorder=bool(bag), mode=mode, context=ctx)
        executor = runner.make_executor(ctx)
        executor.add_node(watch)

        def spin():
            executor.spin_once(timeout_sec=0.05)

        status = None
        if bag:
            Path(bag).parent.mkdir(parents=True, exist_ok=True)
            # each robot's scenario goes into the bag as a record of its own (bag info, bag report)
            robots_file = work / "robots.yaml"
            robots_file.write_text(yaml.safe_dump({namespace_key(n): {
                "scenario_name": sc.name, "parameters": sc.to_param_file()["/**"]["ros__parameters"]
                | {"graph.mode": mode}} for n, sc in scenarios.items()}, sort_keys=True))
            procs.start(*RECORDER, ["--ros-args", "-p", f"output:={Path(bag).resolve()}",
                                    "-p", f"robots_file:={robots_file}"], RECORDER_TAG, realtime=True)
            status = "/" + topics.RECORDER_STATUS

        def one(name: str, ref: str) -> None:
            reports[name] = {}
            try:
                results[name] = run_session(ref, mode=mode, layout=layout, domain_id=dom, timeout=timeout,
                                            quiet=quiet, overrides=overrides, tmp_dir=str(work), strict=strict,
                                            priority=priority, namespace=name, recorder_status=status, stop=stop,
                                            report=reports[name])
            except VerdictError as e:
                results[name], errors[name] = e.result, str(e)
            except (SessionError, S.ScenarioError) as e:
                errors[name] = str(e)
            except Exception as e:          # a thread's traceback would reach no one: the session says it
                errors[name] = f"{type(e).__name__}: {e}"

        try:
            for name, ref in robots:
                threads[name] = threading.Thread(target=one, args=(name, ref), name=f"robot {name}")
                threads[name].start()
            while any(t.is_alive() for t in threads.values()):
                for t in threads.values():
                    t.join(0.05)
                spin()
                procs.raise_if_starved()
                if bag and (p := procs.get(RECORDER_TAG)).poll() is not None:
                    raise SessionError(f"the recorder exited with {p.returncode}; its log "
                                       f"({procs.log_path(RECORDER_TAG)}) ends:\n{procs.tail(RECORDER_TAG)}")
        except SessionError as e:
            stopped = str(e)
        finally:
            stop.set()              # each robot's graph taken down the safe way (a no-op once they ended)
            while any(t.is_alive() for t in threads.values()):     # each bounds its own way down
                try:
                    for t in threads.values():
                        t.join(0.1)
                except SessionError as e:       # a second Ctrl-C: the graphs are on their way down already
                    stopped = stopped or str(e)
        result = {"robots": {n: results[n] for n, _ in robots if n in results},
                  "errors": {n: errors[n] for n, _ in robots if n in errors},
                  "mode": mode, "layout": layout, "domain_id": dom, "partition": partition}
        if stopped:
            result["stopped"] = stopped
        if bag:
            # every robot's graph has ended: the bag holds all that each one said it sent, its way down too
            want = published_counts({n: d for r in reports.values() for n, d in r.get("nodes", {}).items()})
            for r in reports.values():
                want |= r.get("way_down", {})
            if procs.get(RECORDER_TAG).poll() is None:
                result["recorder_drain_s"] = drain(want, lambda: watch.recorded, spin, procs)
                procs.stop(RECORDER_TAG)
            result["bag"] = bag
            result["bag_check"] = {}
            for n, r in result["robots"].items():
                try:
                    result["bag_check"][n] = check_bag(bag, r["nodes"], strict=(mode == "lockstep"),
                                                       nodes=[f"{namespace_key(n)}/{x}" for x in P.ALL_CORE])
                except BagCheckError as e:
                    result["errors"][n] = f"{result['errors'][n]}; {e}" if n in result["errors"] else str(e)
        if priority is not None:
            result["realtime_guard"] = procs.close_guard()
            if result["realtime_guard"]["verdict"]:
                result["errors"]["realtime_guard"] = result["realtime_guard"]["verdict"]
        if not stopped and not result["errors"] and all(c["ok"] for c in result.get("bag_check", {}).values()):
            keep_logs = False
        else:
            result["logs"] = str(work)
        return result
    finally:
        stop.set()
        try:
            if procs is not None:
                if bag and procs.get(RECORDER_TAG).poll() is None:   # stopped early: it holds what came
                    procs.stop(RECORDER_TAG)
                procs.close()
        finally:
            if watch is not None:
                try:
                    teardown(executor, [watch], {"domain": dom}, alone_within=5.0)
                except Exception as e:
                    print(f"warning: supervisor teardown: {e!r}", file=sys.stderr)
            if ctx is not None:
                ctx.try_shutdown()
            _give_back(saved, dom if ours else None, None if keep_logs else work)


def stop_on_signals() -> None:
    """Make SIGTERM and SIGINT (Ctrl-C) raise :class:`SessionError` in the main thread, so that a
    session that is told to stop still takes its graph down (deactivated in reverse, then its
    processes stopped) and says so on one line: by default SIGTERM ends Python at once and leaves
    them running, and Ctrl-C ends in a traceback. For the command-line entry points."""
    def stop(signum, frame):
        raise SessionError(f"stopped by {signal.Signals(signum).name}")
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab session", description=__doc__.split("\n\n")[0])
    ap.add_argument("scenario", nargs="?")
    ap.add_argument("--robot", action="append", metavar="NAME=SCENARIO",
                    help="a robot of its own in namespace /NAME running SCENARIO (repeatable, instead of SCENARIO): "
                         "several robots at once on one domain, one bag")
    ap.add_argument("--bag", help="record every message to this .mcap file (default: bags/<scenario>-<time>.mcap, "
                                  "-2, -3, ... added if another session took that name)")
    ap.add_argument("--no-bag", action="store_true")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--mode", choices=("lockstep", "realtime"), default="lockstep")
    ap.add_argument("--layout", choices=tuple(LAYOUTS), help="default nodes (sides with --hosts)")
    ap.add_argument("--set", action="append", metavar="NAME=VALUE",
                    help="override one scenario parameter (repeatable), e.g. --set trials=2")
    ap.add_argument("--domain-id", type=int)
    ap.add_argument("--timeout", type=float, default=1800.0)
    ap.add_argument("--priority", type=int, metavar="N",
                    help="run the graph's processes and the recorder SCHED_FIFO at priority N (1-97: the real-time guard runs at 98; root or CAP_SYS_NICE)")
    ap.add_argument("--strict", action="store_true",
                    help="end the session when a publisher outside the graph appears on a graph topic")
    ap.add_argument("--view", nargs="?", const=8765, type=int, metavar="PORT",
                    help="serve the graph live to Foxglove over its WebSocket protocol on 127.0.0.1:PORT (default 8765; "
                         "0: any free port), its URL on a line of its own")
    ap.add_argument("--hosts", action="store_true",
                    help="split the graph over two hosts (network namespaces joined by a veth link; root): the robot "
                         "side on one, the control side and the recorder on the other")
    ap.add_argument("--discovery", choices=two_hosts.DISCOVERY,
                    help="with --hosts: how the two sides find each other: multicast (default), peers (static "
                         "unicast peers) or server (a Fast DDS discovery server)")
    a = ap.parse_args(argv)
    if a.discovery and not a.hosts:
        ap.error("--discovery goes with --hosts")
    hosts = (a.discovery or "multicast") if a.hosts else None
    a.layout = a.layout or ("sides" if a.hosts else "nodes")     # the two-process layout is the one split in two
    if bool(a.robot) == bool(a.scenario):
        ap.error("give a SCENARIO or robots (--robot NAME=SCENARIO ...), not both" if a.robot else
                 "a SCENARIO (or --robot NAME=SCENARIO, repeated) is needed")
    stop_on_signals()
    if a.view is not None and not 0 <= a.view <= 65535:
        ap.error(f"--view {a.view}: a port is 0..65535")
    if a.view is not None and a.hosts:
        ap.error("--view does not take --hosts (the view would listen inside the control side's network namespace, "
                 "out of a viewer's reach)")
    if a.robot:
        if a.view is not None:
            ap.error("--view serves one robot's graph; it does not take --robot (run live_view in each namespace)")
        if a.hosts:
            ap.error("--hosts splits one robot's graph over two hosts; it does not take --robot")
        return _main_robots(a)
    bag = None
    try:
        if not a.no_bag and recorder_available():
            bag = a.bag or reserve_bag(S.resolve(a.scenario).stem)
        res = run_session(a.scenario, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id,
                          timeout=a.timeout, overrides=cli.parse_overrides(a.set), strict=a.strict,
                          priority=a.priority, hosts=hosts, view=a.view)
    except VerdictError as e:           # it ran to its end: the summary and the bag stay
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps(e.result, indent=2) + "\n")
        print(f"error: {e}" + (f" (bag: {bag})" if bag else ""), file=sys.stderr)
        return 1
    except (SessionError, S.ScenarioError) as e:
        if bag and not a.bag and not isinstance(e, GraphFault):    # a fault's bag holds the fault
            release_bag(bag)
        print(f"error: {e}", file=sys.stderr)
        return 1
    print(report.table(res))
    if a.mode == "realtime":
        plant = res["nodes"].get(f"{res['namespace'].rstrip('/')}/{P.PLANT}", {})
        keys = ("trial_steps", "missed", "missed_fraction", "overruns", "stale_steps", "latency_ms_p50", "latency_ms_p99")
        print("real time (the trials' steps):", json.dumps({k: plant.get(k) for k in keys}))
    elif res.get("session_end"):
        print("plant:", json.dumps(res["session_end"]))
    if res.get("hosts"):
        h, link = res["hosts"], res["hosts"]["link"]
        print(f"two hosts ({h['discovery']} discovery): the robot side's end of the link sent {link['tx_bytes']} B "
              f"in {link['tx_packets']} packets and received {link['rx_bytes']} B in {link['rx_packets']}")
    for w in res.get("warnings", []):
        print(f"warning from {w}", file=sys.stderr)
    if res["foreign_publishers"]:
        print(f"warning: publishers outside the graph: {strangers(res['foreign_publishers'])} "
              f"(--strict ends a session on them)", file=sys.stderr)
    if res.get("unheard_publishers"):
        print(f"warning: publishers the graph cannot hear (outside its partition): "
              f"{strangers(res['unheard_publishers'])}", file=sys.stderr)
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {a.json}")
    if bag:
        chk = res["bag_check"]
        n = sum(chk["topics"].values())
        print(f"recorded {bag}: {n} messages on {len(chk['topics'])} graph topics, {chk['verdict']}")
        if not chk["ok"]:
            print(f"error: the bag does not hold exactly what the graph published ({chk['verdict']}); logs in "
                  f"{res.get('logs')}", file=sys.stderr)
            return 1
    return 0


def _main_robots(a) -> int:
    """``--robot NAME=SCENARIO ...``: every robot's trials as they come, then its table; the JSON
    holds every robot's summary and every robot's error (written whatever happened)."""
    bag = None
    try:
        robots = parse_robots(a.robot)
        if not a.no_bag and recorder_available():
            bag = a.bag or reserve_bag("-".join(n for n, _ in robots))
        res = run_robots(robots, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id, timeout=a.timeout,
                         overrides=cli.parse_overrides(a.set), strict=a.strict, priority=a.priority)
    except (SessionError, S.ScenarioError) as e:
        if bag and not a.bag:
            release_bag(bag)
        print(f"error: {e}", file=sys.stderr)
        return 1
    failed = bool(res["errors"])
    for name, r in res["robots"].items():
        print(f"\nrobot {name} ({r['namespace']}, {r['scenario']}):")
        print(report.table(r))
        if r.get("session_end") and a.mode == "lockstep":
            print("plant:", json.dumps(r["session_end"]))
        for w in r.get("warnings", []):
            print(f"warning from {name}: {w}", file=sys.stderr)
        if r["foreign_publishers"]:
            print(f"warning: robot {name}: publishers outside the graph: {strangers(r['foreign_publishers'])}",
                  file=sys.stderr)
    for name, chk in res.get("bag_check", {}).items():
        n = sum(chk["topics"].values())
        print(f"recorded {bag}, robot {name}: {n} messages on {len(chk['topics'])} graph topics, {chk['verdict']}")
        failed = failed or not chk["ok"]
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=2) + "\n")
        print(f"wrote {a.json}")
    if res.get("stopped"):          # every robot stopped by it: one line (each robot's own is in the JSON)
        print(f"error: {res['stopped']} (logs in {res['logs']})", file=sys.stderr)
        return 1
    for name, why in res["errors"].items():
        print(f"error: robot {name}: {why}", file=sys.stderr)
    if failed and res.get("logs"):
        print(f"error: logs in {res['logs']}", file=sys.stderr)
    return 1 if failed else 0


def reserve_bag(name: str, directory: str = "bags") -> str:
    """A new bag path ``<directory>/<name>-<time>[-k].mcap``, reserved by creating it empty (O_EXCL):
    two sessions started in the same second get two files (the recorder writes into an empty one)."""
    Path(directory).mkdir(parents=True, exist_ok=True)
    stem = f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    for k in range(1, 1000):
        path = Path(directory) / (f"{stem}.mcap" if k == 1 else f"{stem}-{k}.mcap")
        try:
            os.close(os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644))
            return str(path)
        except FileExistsError:
            continue
    raise SessionError(f"no free bag name for {stem} in {directory}")


def release_bag(path: str) -> None:
    """Remove a reserved bag that nothing was written into (a session that did not start)."""
    try:
        if os.path.getsize(path) == 0:
            os.remove(path)
    except OSError:
        pass


def recorder_available() -> bool:
    try:
        executable(*RECORDER)
        return True
    except SessionError:
        return False


if __name__ == "__main__":
    raise SystemExit(main())
