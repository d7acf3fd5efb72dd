"""A session's plug-ins: what runs beside the graph, each with ``start``, ``poll`` and ``stop``.

A plug-in is started in the session's processes phase (:meth:`Plugin.start`), polled on every turn
of its trials (:meth:`Plugin.poll`) and checked while the graph is brought up (:meth:`Plugin.check`);
:meth:`Plugin.stop` ends it once the trials are over and puts its figures in the result, and
:meth:`Plugin.take_down` ends whatever is left of it however the session ended. A session has the
recorder (a bag), the live view (``--view``), two hosts (``--hosts``) and the real-time guard
(``--priority``) as plug-ins.
"""
from __future__ import annotations

import re
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import yaml

from aan_core import params as P
from rehab_bag.check import BagCheckError, check_bag, published_counts
from rehab_bag.mcap_bag import in_namespace, namespace_key

from . import hosts as two_hosts
from .environment import PARTICIPANT_ENV
from .errors import SessionError
from .watch import drain, drain_graph, lacks, way_down_counts

RECORDER = ("rehab_bag", "bag_recorder")
RECORDER_TAG = "bag_recorder"
VIEW = ("rehab_bag", "live_view")
VIEW_TAG = "live_view"
TRIAL_ACTION = ("aan_controller", "trial_action")
TRIAL_ACTION_TAG = "trial_action"
#: the session's own processes beside the graph
AUX_TAGS = (RECORDER_TAG, VIEW_TAG, TRIAL_ACTION_TAG)
#: of those, the ones whose exit is not the graph's fault (a viewer, the therapist's front)
OPTIONAL_TAGS = (VIEW_TAG, TRIAL_ACTION_TAG)
#: s the live view may take to listen
VIEW_START_S = 30.0


class Plugin:
    """Does nothing by itself; a plug-in overrides what it needs. ``s``: the session
    (:class:`rehab_bringup.graph_session.Session`)."""

    def start(self, s) -> None:
        pass

    def check(self, s) -> None:
        """While the graph is brought up: :class:`SessionError` if the plug-in is lost."""

    def poll(self, s) -> None:
        """On every turn of the session's trials."""

    def stop(self, s, result) -> None:
        """The trials are over: end, and put the figures in ``result`` (a ``SessionResult``)."""

    def take_down(self, s) -> None:
        """However the session ended (an error, a signal): end what is left."""


class Recorder(Plugin):
    """The bag: ``rehab_bag bag_recorder`` writing every message of the graph to ``bag``, at the
    graph's priority (a starved participant stalls the graph), on the control side's host."""

    def __init__(self, bag: str):
        self.bag = bag

    def start(self, s) -> None:
        Path(self.bag).parent.mkdir(parents=True, exist_ok=True)
        s.procs.start(*RECORDER, [*s.ros_args, "-p", f"output:={Path(self.bag).resolve()}",
                                  "-p", f"scenario_name:={s.sc.name}"], RECORDER_TAG, realtime=True,
                      prefix=s.prefix("control"), env=s.side_env("control"))

    def stop(self, s, result) -> None:
        result.recorder_drain_s, _ = drain_graph(s.sup, s.spin, s.procs, RECORDER_TAG)   # the bag check names a loss
        s.procs.stop(RECORDER_TAG)

    def after_graph(self, s, manager=None) -> None:
        """The graph's processes stopped (a fault, a take-down): once it has caught up with their way
        down (``manager``'s deactivations), the recorder stops too."""
        _, missing = drain_graph(s.sup, s.spin, s.procs, RECORDER_TAG, manager, s.down_from)
        s.procs.stop(RECORDER_TAG)
        if missing:
            said = f"{s.ns.lstrip('/')}: " if s.ns else ""
            print(f"warning: {said}{lacks(missing)}", file=sys.stderr)


class SharedRecorder(Plugin):
    """Several robots' one bag (:class:`rehab_bringup.robots.Robots`): a recorder in the root namespace
    for all of them, each robot's scenario stored in the bag as a record of its own (bag info, bag
    report); ``r``: the robots' run, whose supervisor hears the recorder's counts."""

    def __init__(self, bag: str, scenarios: dict, mode: str):
        self.bag, self.scenarios, self.mode = bag, scenarios, mode

    def start(self, r) -> None:
        Path(self.bag).parent.mkdir(parents=True, exist_ok=True)
        robots_file = r.work / "robots.yaml"
        robots_file.write_text(yaml.safe_dump({namespace_key(n): {
            "scenario_name": sc.name, "parameters": sc.to_param_file()["/**"]["ros__parameters"]
            | {"graph.mode": self.mode}} for n, sc in self.scenarios.items()}, sort_keys=True))
        r.procs.start(*RECORDER, ["--ros-args", "-p", f"output:={Path(self.bag).resolve()}",
                                  "-p", f"robots_file:={robots_file}"], RECORDER_TAG, realtime=True)

    def poll(self, r) -> None:
        """:class:`SessionError` once the recorder has exited: every robot is stopped."""
        if (p := r.procs.get(RECORDER_TAG)).poll() is not None:
            raise SessionError(f"the recorder exited with {p.returncode}; its log "
                               f"({r.procs.log_path(RECORDER_TAG)}) ends:\n{r.procs.tail(RECORDER_TAG)}")

    @staticmethod
    def after_graph(s, procs, manager) -> None:
        """One robot's graph deactivated (``s``: its session; ``procs``: the run's, the recorder among
        them): its processes are stopped only once the recorder, which runs on for the others, holds
        that way down (``manager``'s deactivations): a process that exits first takes with it what
        the recorder has not yet received."""
        _, missing = drain(way_down_counts(manager.log, s.down_from), lambda: s.sup.recorded, s.spin, procs,
                           RECORDER_TAG, lambda: s.sup.recorder_reports, owner=False)
        if missing:
            print(f"warning: {s.ns.lstrip('/')}: {lacks(missing)}", file=sys.stderr)

    def stop(self, r, result) -> None:
        """Every robot's graph has ended: the bag holds all that each one said it sent, its way down
        too, once the recorder has drained; then checked per robot (a failed check is its error)."""
        way_down = {t: n for rep in r.reports.values() for t, n in rep.get("way_down", {}).items()}
        want = published_counts({n: d for rep in r.reports.values() for n, d in rep.get("nodes", {}).items()})
        want |= way_down
        if r.procs.get(RECORDER_TAG).poll() is None:
            result.recorder_drain_s, missing = drain(want, lambda: r.watch.recorded, r.spin, r.procs, RECORDER_TAG,
                                                     lambda: r.watch.recorder_reports)
            r.procs.stop(RECORDER_TAG)
            for name, _ in r.robots:            # a robot's loss is its error (its bag check, below, names what it sent)
                checked = name in result.robots
                if mine := {t: c for t, c in missing.items()
                            if in_namespace(t, name) and (t in way_down or not checked)}:
                    result.errors[name] = f"{result.errors[name]}; {lacks(mine)}" if name in result.errors \
                        else lacks(mine)
        result.bag = self.bag
        result.bag_check = {}
        for n, res in result.robots.items():
            try:
                result.bag_check[n] = check_bag(self.bag, res["nodes"], strict=(self.mode == "lockstep"),
                                                nodes=[f"{namespace_key(n)}/{x}" for x in P.ALL_CORE])
            except BagCheckError as e:
                result.errors[n] = f"{result.errors[n]}; {e}" if n in result.errors else str(e)

    def take_down(self, r) -> None:
        if r.procs is not None and RECORDER_TAG in r.procs.tags() and r.procs.get(RECORDER_TAG).poll() is None:
            # stopped early: it holds what came
            r.procs.stop(RECORDER_TAG)


@dataclass(frozen=True)
class View:
    """``--view [PORT] [--view-publish]``: the live view's port (0: any free one) and whether its
    clients may publish to the operator topics (``client_publish``)."""
    port: int = 8765
    publish: bool = False

    def args(self) -> list:
        return ["-p", f"port:={self.port}", *(["-p", "client_publish:=true"] if self.publish else [])]


class LiveView(Plugin):
    """``--view``: ``rehab_bag live_view`` serving the graph to Foxglove (``view``: a :class:`View`,
    or its port alone), started once the graph's trials have started (no condition of the graph's
    start or end counts it: a viewer's process is not the experiment's, and never holds it); its URL
    printed once it listens."""

    def __init__(self, view: View | int):
        self.view = view if isinstance(view, View) else View(port=view)
        self.started = self.url = self.gone = None

    def poll(self, s) -> None:
        if self.started is None and "start" in s.sup.events:
            # lockstep: the session's clock is the plant's simulated one, the view's server time too
            sim = ["-p", "use_sim_time:=true", *(["-r", f"/clock:={s.ns}/clock"] if s.ns else [])] \
                if s.mode == "lockstep" else []
            self._start(s.procs, [*s.ros_args, *self.view.args(), *sim])
        else:
            self._watch(s.procs, s.quiet)

    def _start(self, procs, args) -> None:
        procs.start(*VIEW, args, VIEW_TAG)
        self.started = time.monotonic()

    def _watch(self, procs, quiet: bool) -> None:
        """Once started: its URL said once it listens, or why it does not."""
        if self.started is None or self.url is not None or self.gone is not None:
            return
        url, why = self._url(procs)
        if url:
            self.url = url
            if not quiet:
                print(f"live view: {url} (Foxglove: Open connection, Foxglove WebSocket"
                      f"{'; clients may publish e_stop, safety_reset, trial_manager/command' if self.view.publish else ''})",
                      flush=True)
        elif why or time.monotonic() - self.started > VIEW_START_S:
            self.gone = why or f"it did not listen within {VIEW_START_S:g} s"
            print(f"warning: no live view: {self.gone}", file=sys.stderr)

    @staticmethod
    def _url(procs) -> tuple[str | None, str | None]:
        """``(URL, None)`` once the live view's log names its URL; ``(None, why)`` if it exited first;
        ``(None, None)`` meanwhile."""
        if m := re.search(r"live view on (ws://\S+)", procs.log_path(VIEW_TAG).read_text(errors="replace")):
            return m.group(1), None
        if procs.get(VIEW_TAG).poll() is not None:
            return None, f"it exited with {procs.get(VIEW_TAG).returncode}: {procs.tail(VIEW_TAG, 300).strip()}"
        return None, None

    def stop(self, s, result) -> None:
        if self.started is None:
            return
        result.view = self.url or f"none: {self.gone or 'it did not listen'}"
        result.view_exit = self._end(s.procs)

    def _end(self, procs) -> int | None:
        """Stop it; its exit code if it had exited on its own during the session (warned)."""
        code = procs.get(VIEW_TAG).poll()
        if code is not None and self.gone is None:
            print(f"warning: the live view exited with {code} during the session ({procs.tail(VIEW_TAG, 300)})",
                  file=sys.stderr)
        try:
            procs.stop(VIEW_TAG)
        except SessionError as e:
            print(f"warning: stopping the live view: {e}", file=sys.stderr)
        return code if self.gone is None else None


class SharedLiveView(LiveView):
    """``--view`` with ``--robot`` (:class:`rehab_bringup.robots.Robots`): one view in the root
    namespace for every robot's graph (``all_namespaces``: ``/finger1/joint_states``, ...), started
    with the run's processes. Its clock is the wall's: in lockstep each robot has a simulated clock of
    its own (``/NAME/clock``) and one view cannot follow them all (a viewer plots by
    ``header.stamp``). With ``publish``, clients may publish to every robot's operator topics
    (``publish_namespaces``). ``r``: the robots' run."""

    def __init__(self, view: View, robots: list[str]):
        super().__init__(view)
        self.robots = robots

    def start(self, r) -> None:
        spaces = ["-p", f"publish_namespaces:=[{', '.join('/' + n for n in self.robots)}]"] if self.view.publish else []
        self._start(r.procs, ["--ros-args", *self.view.args(), "-p", "all_namespaces:=true", *spaces])

    def poll(self, r) -> None:
        self._watch(r.procs, r.opts.quiet)

    def stop(self, r, result) -> None:
        self._end(r.procs)


class TrialAction(Plugin):
    """Real time with ``trial_manager.auto`` false (trials on a therapist's demand): the trial action's
    server (``aan_controller trial_action``: ``run_trial``, ``~/end_session``) in a process of its own,
    in the robot's namespace; ``./rehab trial`` and any action client drive the trials through it. Its
    exit is said, never the graph's fault: the topic and the controller's services still drive trials."""

    def start(self, s) -> None:
        s.procs.start(*TRIAL_ACTION, ["--ros-args", *(["-r", f"__ns:={s.ns}"] if s.ns else [])], TRIAL_ACTION_TAG)
        if not s.quiet:
            print(f"trials on demand: the action {s.ns}/run_trial (./rehab trial start|abort|status|end)", flush=True)

    def stop(self, s, result) -> None:
        if (code := s.procs.get(TRIAL_ACTION_TAG).poll()) is not None:
            print(f"warning: the trial action's server exited with {code} during the session "
                  f"({s.procs.tail(TRIAL_ACTION_TAG, 300)})", file=sys.stderr)
        try:
            s.procs.stop(TRIAL_ACTION_TAG)
        except SessionError as e:
            print(f"warning: stopping the trial action's server: {e}", file=sys.stderr)


class TwoHosts(Plugin):
    """``--hosts``: the graph split over two hosts (:mod:`rehab_bringup.hosts`), discovering with
    ``discovery``; the session's own participant on the control side's host."""

    def __init__(self, discovery: str):
        self.discovery = discovery
        self.net = None

    def start(self, s) -> None:
        self.net = two_hosts.TwoHosts(self.discovery)
        self.net.up(s.work)
        self.net.enter("control")        # the session's own participant on the control side's host
        if not s.quiet:
            c = self.env("control", s.env)
            print(f"domain {s.dom} on two hosts ({self.discovery} discovery): to attach on the control side, ip netns "
                  f"exec {self.net.ns['control']} env ROS_DOMAIN_ID={s.dom} " + " ".join(
                      f"{k}={c[k]}" for k in PARTICIPANT_ENV if k in c) + " <command>", flush=True)

    def env(self, side: str, base: dict) -> dict:
        return two_hosts.side_env(self.discovery, side, base)

    def prefix(self, side: str) -> list:
        return self.net.prefix(side)

    def check(self, s) -> None:
        self.net.check()

    def stop(self, s, result) -> None:       # what crossed the link: the graph's traffic, not shared memory
        result.hosts = {"discovery": self.discovery, "namespaces": dict(self.net.ns),
                        "addresses": dict(two_hosts.ADDRESS), "link": self.net.link_bytes()}

    def take_down(self, s) -> None:
        if self.net is not None:
            self.net.down()          # back home, the namespaces and their link removed


class Guard(Plugin):
    """``--priority``: the real-time guard that :class:`~rehab_bringup.processes.Processes` runs above
    a graph at SCHED_FIFO; stopped once nothing runs at real-time priority, its largest figures kept."""

    def stop(self, s, result) -> None:
        result.realtime_guard = s.procs.close_guard()
        if result.realtime_guard is not None and result.realtime_guard["verdict"]:
            raise SessionError(f"{result.realtime_guard['verdict']}, and the session failed (logs in {s.work})")
