"""``./rehab session``: run a scenario through the node graph as separate processes.

Starts the same executables ``ros2 run`` would (resolved through the ament index), in one of the
layouts, on a session-private ``ROS_DOMAIN_ID`` with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``;
prints a line per trial; stops every process with SIGTERM (no orphans, shared memory released);
writes the same JSON summary as ``./rehab offline`` with ``"mode"`` set.

The session itself is :class:`rehab_bringup.graph_session.Session` (one robot's graph, in phases,
with its plug-ins) and :class:`rehab_bringup.robots.Robots` (several at once); this module is their
command line and the functions a caller runs them with.
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import time
from pathlib import Path

from aan_core import cli, report
from aan_core import params as P
from aan_core import scenario as S

from . import environment
from . import hosts as two_hosts
from .environment import fastdds_profile, session_env
from .errors import GraphFault, SessionError, VerdictError
from .graph_session import LAYOUTS, SESSION_TIMEOUT_S, Options, Session
from .plugins import RECORDER, View
from .processes import executable
from .result import realtime_verdict
from .robots import Robots, parse_robots
from .watch import strangers

__all__ = ["LAYOUTS", "SessionError", "VerdictError", "run_session", "run_robots", "parse_robots", "session_env",
           "fastdds_profile", "realtime_verdict", "stop_on_signals", "main"]


def participant_env(hosts: str | None) -> dict | None:
    """The environment of the session's own DDS participant: the control side's with two hosts
    (``hosts``: their discovery), this process's own (None) otherwise."""
    return two_hosts.side_env(hosts, "control", environment.with_defaults(os.environ)) if hosts else None


def run_session(scenario_ref: str, *, mode: str = "lockstep", layout: str = "nodes", bag: str | None = None,
                domain_id: int | None = None, timeout: float = SESSION_TIMEOUT_S, quiet: bool = False,
                overrides: dict | None = None, tmp_dir: str | None = None, strict: bool = False,
                priority: int | None = None, namespace: str = "/", hosts: str | None = None,
                view: int | None = None, view_publish: bool = False) -> dict:
    """Run the graph on a scenario; returns the JSON summary (raises :class:`SessionError`).

    ``tmp_dir``: where the session's working directory (process and ROS logs, the parameter file)
    goes; default the system's temporary directory. It is removed after a session that succeeded.

    ``domain_id``: use that ROS_DOMAIN_ID (locked like an allocated one); default: a free one.
    ``strict``: a publisher outside the graph on a graph topic, graph topics under a namespace that is no
    robot of the session, or a client of a graph node's parameter or lifecycle service ends the session
    (otherwise each is named: ``foreign_publishers``, ``other_namespaces``, ``service_clients``, and the
    warnings).
    ``priority``: run the graph's processes and the recorder SCHED_FIFO at this priority (real time:
    they then outrank everything else on the machine; all at one priority, because a participant
    starved by the others stalls them in turn).
    ``namespace``: the robot's (``/finger1``): every node of the graph runs in it, with its topics,
    its clock and the session's own supervisor.
    ``view``: also serve the graph live to Foxglove on this port (``live_view``; 0: any free one);
    the JSON's ``"view"`` is its URL. ``view_publish``: its clients may publish to the robot's
    operator topics (``e_stop``, ``safety_reset``, ``trial_manager/command``).
    ``hosts``: the graph split over two hosts (:mod:`rehab_bringup.hosts`: two network namespaces and
    a veth link; the two-process layout, the robot side on one, the control side, the recorder and
    this session's participant on the other), discovering with this (``multicast``, ``peers``,
    ``server``); the JSON's ``"hosts"`` says what crossed the link.

    The process environment is prepared here unless ``main`` did (:mod:`rehab_bringup.environment`).
    """
    opts = Options(mode=mode, layout=layout, bag=bag, domain_id=domain_id, timeout=timeout, quiet=quiet,
                   overrides=overrides, tmp_dir=tmp_dir, strict=strict, priority=priority, namespace=namespace,
                   hosts=hosts, view=View(view, view_publish) if view is not None else None)
    with environment.prepared(participant_env(hosts)):
        return Session(scenario_ref, opts).run().to_json()


def run_robots(robots: list[tuple[str, str]], *, mode: str = "lockstep", layout: str = "nodes",
               bag: str | None = None, domain_id: int | None = None, timeout: float = SESSION_TIMEOUT_S,
               quiet: bool = False, overrides: dict | None = None, tmp_dir: str | None = None, strict: bool = False,
               priority: int | None = None, view: int | None = None, view_publish: bool = False) -> dict:
    """Several robots on one domain, each its own graph in its namespace (``robots``: ``[(name,
    scenario)]``), run at once (:class:`rehab_bringup.robots.Robots`), one recorder in the root
    namespace for all of them (``bag``). ``overrides`` apply to every robot. ``view``: one live view
    for all of them on this port, each robot's topics under its namespace (``view_publish``: its
    clients may publish to every robot's operator topics).

    Returns ``{"robots": {name: its session's summary}, "errors": {name: why}, "bag_check": {name:
    its check}, ...}``: a robot's fault ends that robot's session only (the others run on; a clinic's
    second patient is not stopped by the first one's robot), and is named in ``errors``. Ctrl-C,
    SIGTERM or the recorder's loss stop every robot's graph the safe way and are named in
    ``"stopped"``; the bag then holds their way down. :class:`SessionError` only for what stops all
    of them before they run (a bad scenario, no domain).
    """
    opts = Options(mode=mode, layout=layout, bag=bag, domain_id=domain_id, timeout=timeout, quiet=quiet,
                   overrides=overrides, tmp_dir=tmp_dir, strict=strict, priority=priority,
                   view=View(view, view_publish) if view is not None else None)
    with environment.prepared():
        return Robots(robots, opts).run().to_json()


def stop_on_signals() -> None:
    """Make SIGTERM and SIGINT (Ctrl-C) raise :class:`SessionError` in the main thread, so that a
    session that is told to stop still takes its graph down (deactivated in reverse, then its
    processes stopped) and says so on one line: by default SIGTERM ends Python at once and leaves
    them running, and Ctrl-C ends in a traceback. For the command-line entry points."""
    def stop(signum, frame):
        raise SessionError(f"stopped by {signal.Signals(signum).name}")
    signal.signal(signal.SIGTERM, stop)
    signal.signal(signal.SIGINT, stop)


def _parser() -> argparse.ArgumentParser:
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
    ap.add_argument("--timeout", type=float, default=SESSION_TIMEOUT_S)
    ap.add_argument("--priority", type=int, metavar="N",
                    help="run the graph's processes and the recorder SCHED_FIFO at priority N (1-97: the real-time guard runs at 98; root or CAP_SYS_NICE)")
    ap.add_argument("--strict", action="store_true",
                    help="end the session on what is otherwise only named: a publisher outside the graph on a graph "
                         "topic, graph topics under a namespace no robot of the session has, a client of a "
                         "graph node's parameter or lifecycle service")
    ap.add_argument("--view", nargs="?", const=8765, type=int, metavar="PORT",
                    help="serve the graph live to Foxglove over its WebSocket protocol on 127.0.0.1:PORT (default 8765; "
                         "0: any free port), its URL on a line of its own; with --robot one view for all robots")
    ap.add_argument("--view-publish", action="store_true",
                    help="with --view: let its Foxglove clients publish to the operator topics (e_stop, safety_reset, "
                         "trial_manager/command; every robot's with --robot) and to nothing else")
    ap.add_argument("--hosts", action="store_true",
                    help="split the graph over two hosts (network namespaces joined by a veth link; root): the robot "
                         "side on one, the control side and the recorder on the other")
    ap.add_argument("--discovery", choices=two_hosts.DISCOVERY,
                    help="with --hosts: how the two sides find each other: multicast (default), peers (static "
                         "unicast peers) or server (a Fast DDS discovery server)")
    return ap


def _checked(ap, argv):
    """The parsed options, refused as the parser refuses (exit 2) where they do not go together."""
    a = ap.parse_args(argv)
    if a.discovery and not a.hosts:
        ap.error("--discovery goes with --hosts")
    a.layout = a.layout or ("sides" if a.hosts else "nodes")     # the two-process layout is the one split in two
    if bool(a.robot) == bool(a.scenario):
        ap.error("give a SCENARIO or robots (--robot NAME=SCENARIO ...), not both" if a.robot else
                 "a SCENARIO (or --robot NAME=SCENARIO, repeated) is needed")
    return a


def _refused_together(ap, a) -> None:
    if a.view is not None and not 0 <= a.view <= 65535:
        ap.error(f"--view {a.view}: a port is 0..65535")
    if a.view is not None and a.hosts:
        ap.error("--view does not take --hosts (the view would listen inside the control side's network namespace, "
                 "out of a viewer's reach)")
    if a.view_publish and a.view is None:
        ap.error("--view-publish goes with --view")
    if a.robot:
        if a.hosts:
            ap.error("--hosts splits one robot's graph over two hosts; it does not take --robot")


def _writable_paths(a) -> str | None:
    """Why ``--json`` or ``--bag`` cannot be written (:func:`aan_core.cli.unwritable`), or None: said
    before anything starts, so that a session's results are never lost at its end."""
    for flag, path in (("--json", a.json), ("--bag", a.bag)):
        if path and (why := cli.unwritable(path)):
            return f"{flag} {path}: {why}"
    return None


def main(argv=None) -> int:
    ap = _parser()
    a = _checked(ap, argv)
    hosts = (a.discovery or "multicast") if a.hosts else None
    stop_on_signals()
    _refused_together(ap, a)
    why = _writable_paths(a)
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 2
    environment.prepare(participant_env(hosts))     # once, before any thread: nothing changes it afterwards
    if a.robot:
        return _main_robots(a)
    return _main_one(a, hosts)


def _write_json(path: str | None, res: dict, say: bool = True) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(res, indent=2) + "\n")
        if say:
            print(f"wrote {path}")


def _main_one(a, hosts: str | None) -> int:
    """One robot's session: its trials as they come, its table, its figures and warnings, its JSON."""
    bag = None
    try:
        if not a.no_bag and recorder_available():
            bag = a.bag or reserve_bag(S.resolve(a.scenario).stem)
        res = run_session(a.scenario, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id,
                          timeout=a.timeout, overrides=cli.parse_overrides(a.set), strict=a.strict,
                          priority=a.priority, hosts=hosts, view=a.view, view_publish=a.view_publish)
    except VerdictError as e:           # it ran to its end: the summary and the bag stay
        _write_json(a.json, e.result, say=False)
        print(f"error: {e}" + (f" (bag: {bag})" if bag else ""), file=sys.stderr)
        return 1
    except (SessionError, S.ScenarioError) as e:
        if bag and not a.bag and not isinstance(e, GraphFault):    # a fault's bag holds the fault
            release_bag(bag)
        print(f"error: {e}", file=sys.stderr)
        return 1
    _print_result(res, a.mode)
    _write_json(a.json, res)
    fault = report.fault(res)           # a faulted trial measures the safety hold, not the law: not a result
    if fault:
        print(f"error: {fault}", file=sys.stderr)
    if bag:
        chk = res["bag_check"]
        n = sum(chk["topics"].values())
        print(f"recorded {bag}: {n} messages on {len(chk['topics'])} graph topics, {chk['verdict']}")
        if not chk["ok"]:
            print(f"error: the bag does not hold exactly what the graph published ({chk['verdict']}); logs in "
                  f"{res.get('logs')}", file=sys.stderr)
            return 1
    return 1 if fault else 0


def _print_result(res: dict, mode: str) -> None:
    print(report.table(res))
    if mode == "realtime":
        plant = res["nodes"].get(f"{res['namespace'].rstrip('/')}/{P.ROBOT_SIM}", {})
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


def _main_robots(a) -> int:
    """``--robot NAME=SCENARIO ...``: every robot's trials as they come, then its table; the JSON
    holds every robot's summary and every robot's error (written whatever happened)."""
    bag = None
    try:
        robots = parse_robots(a.robot)
        if not a.no_bag and recorder_available():
            bag = a.bag or reserve_bag("-".join(n for n, _ in robots))
        res = run_robots(robots, mode=a.mode, layout=a.layout, bag=bag, domain_id=a.domain_id, timeout=a.timeout,
                         overrides=cli.parse_overrides(a.set), strict=a.strict, priority=a.priority,
                         view=a.view, view_publish=a.view_publish)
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
    _write_json(a.json, res)
    if res.get("stopped"):          # every robot stopped by it: one line (each robot's own is in the JSON)
        print(f"error: {res['stopped']} (logs in {res['logs']})", file=sys.stderr)
        return 1
    for name, why in res["errors"].items():
        print(f"error: robot {name}: {why}", file=sys.stderr)
    for name, r in res["robots"].items():
        fault = report.fault(r) if r.get("trials") else None
        if fault:
            print(f"error: robot {name}: {fault}", file=sys.stderr)
            failed = True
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
