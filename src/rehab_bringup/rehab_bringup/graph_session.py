"""One robot's session as an object with phases (:class:`Session`): its domain, its processes and
plug-ins, the graph's bring-up, its trials, its results, its take-down.

The process environment is not touched here: :mod:`rehab_bringup.environment` prepared it before
any session (or thread) started, and every child process gets its own explicitly.
"""
from __future__ import annotations

import shutil
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import rclpy
import yaml

from aan_core import params as P
from aan_core import scenario as S
from rehab_bag.check import BagCheckError, check_bag
from rehab_bag.mcap_bag import namespace_key
from rehab_runtime import domains, runner, settings, topics, trust
from rehab_runtime.domains import DomainError
from rehab_runtime.teardown import teardown

from . import environment
from . import hosts as two_hosts
from .errors import GraphFault, NoAnswer, SessionError, VerdictError
from .lifecycle import LifecycleManager
from .plugins import (AUX_TAGS, OPTIONAL_TAGS, Guard, LiveView, Plugin, Recorder, SharedRecorder, TrialAction,
                      TwoHosts, View)
from .processes import Processes, clean_stale_shm, fifo_priority_error
from .result import SessionResult, realtime_verdict
from .states import Phase
from .supervisor import SessionSupervisor
from .watch import DRAIN_MAX_S, GraphWatch, refuse_intruders, strangers, way_down_counts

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
#: s a session may take in all unless told otherwise (``--timeout``)
SESSION_TIMEOUT_S = 1800.0
#: s beyond the session's own bounds after which the real-time guard demotes a graph the runner could not stop
GUARD_GRACE_S = 60.0
#: s the graph's processes may take to offer their lifecycle services, and each node to answer a transition
BRING_UP_S = 120.0
#: how long (s) a refusal naming a nameless endpoint waits for discovery to name its node
NAMING_S = 3.0


def check_layout(layout: str) -> None:
    if layout not in LAYOUTS:
        raise SessionError(f"unknown layout {layout!r}; layouts: {', '.join(LAYOUTS)}")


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


def scenario_of(scenario_ref: str, overrides: dict | None, ns: str):
    """The scenario and the graph's node names in namespace ``ns``; :class:`SessionError` if the
    scenario file has a section that reaches none of them (it would be applied to nothing)."""
    scenario_file = S.resolve(scenario_ref)
    sc = settings.load(scenario_file, overrides)
    nodes = [f"{ns}/{n}" for n in P.ALL_CORE]
    if stray := S.sections_reaching_no_node(S.sections_of(scenario_file), nodes):
        raise SessionError(f"{scenario_ref}: section {stray[0]!r} reaches no node of the graph ({', '.join(nodes)}); "
                           f"its parameters would not be applied (a node in any namespace: '/**/<node>')")
    return sc, nodes


@dataclass
class Domain:
    """A session's ROS domain: its id, whether the lock was taken here (released at the end), the
    Fast DDS profile and the partition it puts the graph in."""
    id: int
    ours: bool
    profile: str
    partition: str | None

    @classmethod
    def take(cls, domain_id: int | None, priority: int | None, announce: bool, warn: bool = True) -> "Domain":
        """Check ``priority``, take the domain (``domain_id`` or a free one) and read the graph's
        partition from the Fast DDS profile. ``announce``: print the line a user needs to attach;
        ``warn``: say so when the profile gives no partition."""
        if priority is not None and (why := fifo_priority_error(priority)):
            raise SessionError(f"--priority {priority}: {why}")
        ours = domain_id is None or not domains.holds(domain_id)    # release only a lock taken here
        try:
            dom = domains.allocate_domain(domain_id)
        except DomainError as e:
            raise SessionError(str(e)) from None
        profile = environment.home()["FASTRTPS_DEFAULT_PROFILES_FILE"]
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
        return cls(dom, ours, profile, partition)

    def release(self) -> None:
        if self.ours:
            domains.release_domain(self.id)


@dataclass
class Options:
    """How a session runs (``./rehab session``'s options; :func:`rehab_bringup.session.run_session`)."""
    mode: str = "lockstep"
    layout: str = "nodes"
    bag: str | None = None
    domain_id: int | None = None
    timeout: float = SESSION_TIMEOUT_S
    quiet: bool = False
    overrides: dict | None = None
    tmp_dir: str | None = None
    strict: bool = False
    priority: int | None = None
    namespace: str = "/"
    hosts: str | None = None        # discovery across two hosts
    view: View | None = None        # the live view: its port, whether clients may publish


@dataclass
class Member:
    """A session that is one robot of several (:class:`rehab_bringup.robots.Robots`): the status topic
    of the recorder the caller runs for all, and the event that stops every robot's session."""
    recorder_status: str | None         # None: not recorded
    stop: threading.Event
    robots: tuple = ()                  # every robot's namespace ("/name") of the session
    recorder_procs: Processes | None = None     # the caller's processes, its recorder among them


class Session:
    """One robot's graph run on a scenario; :meth:`run` returns its :class:`SessionResult` (raises
    :class:`SessionError`). ``member``: one robot of several (the caller records, cleans up shared
    memory and announces the domain once for all)."""

    def __init__(self, scenario_ref: str, opts: Options, member: Member | None = None):
        check_layout(opts.layout)
        self.opts, self.member, self.phase = opts, member, Phase.CHECKED
        self.mode, self.quiet, self.bag = opts.mode, opts.quiet, opts.bag
        self.ns = namespace_key(opts.namespace)
        self.sc, self.nodes = scenario_of(scenario_ref, opts.overrides, self.ns)
        self.recorded = bool(opts.bag) or (member is not None and member.recorder_status is not None)
        self.hosts = self._hosts(opts)
        self.recorder = Recorder(opts.bag) if opts.bag else None
        self.plugins: list[Plugin] = [p for p in (
            self.hosts, self.recorder, LiveView(opts.view) if opts.view is not None else None,
            TrialAction() if self.mode == "realtime" and not self.sc["trial_manager.auto"] else None,
            Guard() if opts.priority is not None else None) if p is not None]
        self.domain = self.work = self.env = self.ros_args = None
        self.procs = self.ctx = self.sup = self.executor = self.manager = None
        self.t0 = None
        self.ended = False          # the graph ended its session (or a fault took it down): nothing to deactivate
        self.keep_logs = True
        self._stopped = False
        #: what the nodes said they sent and the way down carried out, however the session ended
        self.final_nodes: dict = {}
        self.way_down: dict = {}
        self.down_from: dict = {}          # the recorder's counts as the way down began (what it adds is the way down)

    @staticmethod
    def _hosts(opts: Options) -> TwoHosts | None:
        if opts.hosts is None:
            return None
        if opts.layout != "sides":
            raise SessionError(f"--hosts runs the two-process layout (sides: the robot side on one host, the "
                               f"control side on the other), not {opts.layout!r}")
        if why := two_hosts.unavailable():
            raise SessionError(f"--hosts: two hosts cannot be made here: {why}")
        return TwoHosts(opts.hosts)

    @property
    def dom(self) -> int:
        return self.domain.id

    # --- the phases ---------------------------------------------------------------------------

    def run(self) -> SessionResult:
        self.domain = Domain.take(self.opts.domain_id, self.opts.priority, warn=self.member is None,
                                  announce=not self.quiet and self.member is None and self.hosts is None)
        self.phase = Phase.DOMAIN
        try:
            self.start_processes()
            self.bring_up()
            self.trials()
            return self.results()
        except VerdictError:
            raise                   # its summary names the logs ("logs")
        except SessionError as e:
            if self.work is not None and str(self.work) not in str(e):    # e.g. stopped by SIGTERM: say where
                raise type(e)(f"{e} (logs in {self.work})") from e
            raise
        finally:
            self.take_down()

    def start_processes(self) -> None:
        """The working directory, the processes' environment and parameters, the plug-ins started
        (two hosts first, the recorder before the graph), the session's own supervisor, the graph."""
        self.work = Path(tempfile.mkdtemp(prefix="rehab-session-", dir=self.opts.tmp_dir))
        self.env = environment.session_env(self.dom, str(self.work / "log"))
        self.ros_args = ["--ros-args", "--params-file",
                         str(parameter_file(self.sc, self.mode, self.recorded, self.work / "scenario.yaml"))]
        if self.ns:
            self.ros_args += ["-r", f"__ns:={self.ns}"]
        if self.member is None:         # a caller of several robots has cleaned up once for all
            clean_stale_shm()
        # a graph at real-time priority is demoted by a guard above it if it outlives every bound here
        self.procs = Processes(self.work, self.env, keep_fds=(domains.domain_lock_fd(self.dom),),
                               priority=self.opts.priority,
                               deadline_s=self.opts.timeout + DRAIN_MAX_S + GUARD_GRACE_S)
        if self.hosts is not None:
            self.hosts.start(self)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=self.dom)
        self.sup = SessionSupervisor(trials=self.sc.trials, with_recorder=self.recorded,
                                     periodic=(self.mode == "realtime"), mode=self.mode,
                                     recorder_status=self.member.recorder_status if self.member else None,
                                     robots=self.member.robots if self.member else (), own_pids=self.procs.pids,
                                     namespace=self.ns or "/", context=self.ctx)
        self.executor = runner.make_executor(self.ctx)
        self.executor.add_node(self.sup)
        for p in self.plugins:
            if p is not self.hosts:
                p.start(self)
        for k, (pkg, exe, extra) in enumerate(LAYOUTS[self.opts.layout]):
            side = two_hosts.SIDES[k] if self.hosts else None     # sides: the robot's process first, then the control's
            self.procs.start(pkg, exe, [*extra, *self.ros_args], f"{exe}{k}", realtime=True,
                             prefix=self.prefix(side), env=self.side_env(side))
        self.t0 = time.monotonic()
        self.phase = Phase.PROCESSES

    def bring_up(self) -> None:
        """Every node configured, then activated in the safe order (:class:`LifecycleManager`)."""
        self.manager = LifecycleManager(self.sup, self.spin, self._lost, namespace=self.ns or "/")
        timeout = self.opts.timeout
        try:
            self.manager.bring_up(min(BRING_UP_S, timeout))
        except NoAnswer as e:           # alive but silent: where each process is (a hang in DDS set-up, ...)
            said = str(e) if time.monotonic() - self.t0 < timeout else f"session did not finish within {timeout} s: {e}"
            raise SessionError(f"{said}; the processes' stacks:\n{self.procs.stacks()}\n") from None
        except SessionError as e:
            if time.monotonic() - self.t0 < timeout:
                raise self._strangers_named(e) from None
            raise SessionError(f"session did not finish within {timeout} s: {e}") from None
        if self.mode == "realtime":
            self.sup.expect_periodic(self.nodes)
        self.phase = Phase.BRING_UP

    def _strangers_named(self, e: SessionError) -> SessionError:
        """A node's refusal that counted an endpoint discovery had not named yet (a stranger's node name
        follows its endpoint, by a moment on a busy machine): ``e`` with the strangers on the graph's
        topics the graph API names within :data:`NAMING_S` (``e`` itself if it names none then)."""
        if trust.NAMELESS not in str(e):
            return e
        deadline = time.monotonic() + NAMING_S
        while True:
            named = {self.sup.resolve_topic_name(t): who for t in topics.PUBLISHERS
                     if (who := [w for w in trust.strangers(self.sup, t, mode=self.mode)
                                 if not w.startswith(trust.NAMELESS)])}
            if named or time.monotonic() >= deadline:
                break
            try:
                self.spin()
            except SessionError:        # stopped with the other robots: the refusal stays the cause
                break
        return type(e)(f"{e}; named by the graph API {NAMING_S:g} s later at most: {strangers(named)}") if named else e

    def trials(self) -> None:
        """The trials, until the graph ends its session; a lost process of it is a :class:`GraphFault`
        (the rest held in their safe state, recorded, then stopped; the bag named)."""
        watch = GraphWatch(self.sc, self.sup, self.spin, self.procs, self.nodes, self.procs.tags(exclude=AUX_TAGS),
                           timeout=self.opts.timeout, t0=self.t0, quiet=self.quiet, strict=self.opts.strict,
                           robot=self.ns.lstrip("/"), poll=[lambda p=p: p.poll(self) for p in self.plugins],
                           skip=OPTIONAL_TAGS)
        try:
            watch.run()
            self.ended = True
        except GraphFault as e:
            self.ended = True
            self.procs.terminate(exclude=AUX_TAGS)
            if self.recorder is not None:
                self.recorder.after_graph(self)
                raise GraphFault(f"{e}\nthe bag, up to the fault and the stop: {self.bag}") from None
            raise
        self.phase = Phase.TRIALS

    def results(self) -> SessionResult:
        """The result, once every plug-in stopped (the recorder drained first, then the view, the
        guard); the bag checked; :class:`VerdictError` for a real-time verdict that fails, and
        :class:`SessionError` for a stop or e-stop in the trials."""
        result = self._figures()
        for p in self.plugins:
            p.stop(self, result)
        if self.bag:
            result.bag = self.bag
            try:
                result.bag_check = check_bag(self.bag, self.sup.diagnostics, strict=(self.mode == "lockstep"),
                                             nodes=self.nodes)
            except BagCheckError as e:
                raise SessionError(str(e)) from None
        result.warnings = self.procs.warnings()
        if self.mode == "realtime":
            result.verdict = realtime_verdict(self.sc, result.to_json(), self.ns, self.opts.priority)
        if result.checks_passed:
            self.keep_logs = False       # a failed session keeps them: its error names the directory
        else:
            result.logs = str(self.work)
        self.phase = Phase.RESULTS
        if result.verdict is not None and not result.verdict["ok"]:
            remedy = result.verdict.get("remedy")
            raise VerdictError("real-time verdict: " + "; ".join(result.verdict["reasons"])
                               + (f"; remedy: {remedy}" if remedy else ""), result.to_json())
        if held := result.held():      # lockstep: a stop or an e-stop engaged, the trials are not the experiment's
            raise SessionError("an e-stop or protective stop engaged during the session (" + "; ".join(
                f"{n}: {r}" for n, r in held.items()) + f"): its trials are not the scenario's (logs in {self.work})")
        return result

    def _figures(self) -> SessionResult:
        sc, sup, ev = self.sc, self.sup, self.sup.events
        return SessionResult(
            scenario=sc.name, namespace=self.ns or "/", mode=self.mode, layout=self.opts.layout, dt=sc.dt,
            trial_period=sc.trial_period, changed_from_preset=sc.changed_from_preset(), domain_id=self.dom,
            partition=self.domain.partition, wall_time_s=time.monotonic() - self.t0,
            startup_s=ev["start"][0] - self.t0 if "start" in ev else None,
            run_s=(ev["session_end"][0] - ev["start"][0] if "start" in ev and "session_end" in ev else None),
            session_end=ev["session_end"][1].get("counters", {}) if "session_end" in ev else {},
            trials=sorted(sup.summaries, key=lambda t: t["index"]),
            nodes=dict(sup.diagnostics), foreign_publishers=dict(sup.foreign),
            rejected_by_supervisor=dict(sup.rejected), lifecycle=list(self.manager.log),
            silent_nodes=dict(sup.silent) if self.mode == "realtime" else None,
            unheard_publishers=dict(sup.unheard), unheard_subscribers=dict(sup.names.unheard_subscribers),
            impostors=dict(sup.names.impostors), ghosts=dict(sup.names.ghosts),
            other_namespaces=dict(sup.names.other_namespaces), service_clients=dict(sup.names.service_clients),
            changed_between_trials=sup.changed_between_trials(),
            trial_periods_s={str(i): p for i, p in sorted(sup.periods.items()) if abs(p - sc.trial_period) > 1e-9})

    def take_down(self) -> None:
        """However the session ended: a graph still up taken down the safe way (deactivated in reverse,
        its processes stopped, the recorder after them), the supervisor's departure, the hosts, the
        domain lock and (after a success) the working directory given back."""
        self.phase = Phase.TAKE_DOWN
        said = f"{self.ns.lstrip('/')}: " if self.ns else ""          # a robot of several: which one
        try:
            try:
                if self.manager is not None and not self.ended:   # stopped (Ctrl-C, SIGTERM, an error)
                    self.down_from = dict(self.sup.recorded) if self.sup is not None else {}
                    for why in self.manager.take_down():
                        print(f"warning: {said}{why}", file=sys.stderr)
                    if self.recorder is not None:   # the recording ends after the graph: it holds the way down
                        self.procs.terminate(exclude=AUX_TAGS)
                        self.recorder.after_graph(self, self.manager)
                    elif self.member is not None and self.member.recorder_procs is not None:
                        SharedRecorder.after_graph(self, self.member.recorder_procs, self.manager)
            except Exception as e:
                print(f"warning: {said}deactivating the graph: {e!r}", file=sys.stderr)
            finally:
                if self.procs is not None:
                    self.procs.close()
            self._supervisor_leaves(said)
        finally:                    # whatever failed above (a second Ctrl-C included)
            try:
                for p in self.plugins:
                    p.take_down(self)
            finally:
                self.domain.release()
                if not self.keep_logs:
                    shutil.rmtree(self.work, ignore_errors=True)
                self.phase = Phase.DONE

    def _supervisor_leaves(self, said: str) -> None:
        if self.sup is not None:
            try:
                # every process of the session has ended: their departures are in before ours goes
                teardown(self.executor, [self.sup], {"domain": self.dom}, alone_within=5.0)
            except Exception as e:      # the rest of this cleanup must still run
                print(f"warning: {said}supervisor teardown: {e!r}", file=sys.stderr)
            self.final_nodes = dict(self.sup.diagnostics)
            self.way_down = way_down_counts(self.manager.log, self.down_from) if self.manager is not None else {}
        if self.ctx is not None:
            self.ctx.try_shutdown()

    # --- what the phases share ----------------------------------------------------------------

    def spin(self) -> None:
        """One turn of the supervisor; once a member's stop is set, :class:`SessionError` (once: the
        way down spins too)."""
        if self.member is not None and self.member.stop.is_set() and not self._stopped:
            self._stopped = True
            raise SessionError("stopped with the other robots")
        self.executor.spin_once(timeout_sec=0.05)

    def _lost(self) -> None:
        """While the graph is brought up: :class:`SessionError` if a process of it, or a plug-in, is lost."""
        self.procs.raise_if_starved()
        refuse_intruders(self.sup)
        for p in self.plugins:
            p.check(self)
        if failed := self.procs.failed(exclude=OPTIONAL_TAGS):
            tag, p = failed
            raise SessionError(f"process {tag} exited with {p.returncode} while the graph was brought up; its "
                               f"log ({self.procs.log_path(tag)}) ends:\n{self.procs.tail(tag)}")

    def side_env(self, side: str | None) -> dict | None:
        """The environment of a process on ``side`` with two hosts; None (the session's) otherwise."""
        return self.hosts.env(side, self.env) if self.hosts is not None and side else None

    def prefix(self, side: str | None) -> tuple:
        return tuple(self.hosts.prefix(side)) if self.hosts is not None and side else ()
