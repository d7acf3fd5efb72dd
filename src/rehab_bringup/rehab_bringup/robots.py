"""Several robots at once on one domain (:class:`Robots`): each robot's :class:`Session` in a thread
of its own, one recorder in the root namespace for all of them (and with ``--view`` one live view).

No thread writes the process environment: it was prepared once before the first of them
(:mod:`rehab_bringup.environment`), each child process gets its own, and each session takes its
namespace, domain and recorder as arguments.
"""
from __future__ import annotations

import re
import shutil
import sys
import tempfile
import threading
from pathlib import Path

import rclpy

from aan_core import scenario as S
from rehab_bag.mcap_bag import namespace_key
from rehab_runtime import domains, runner, topics
from rehab_runtime.teardown import teardown

from . import environment
from .errors import SessionError, VerdictError
from .graph_session import GUARD_GRACE_S, Domain, Member, Options, Session, check_layout, scenario_of
from .plugins import SharedLiveView, SharedRecorder
from .processes import Processes, clean_stale_shm
from .result import RobotsResult
from .states import Phase
from .supervisor import SessionSupervisor
from .watch import DRAIN_MAX_S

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


class Robots:
    """Several robots on one domain, each its own graph in its namespace (``robots``: ``[(name,
    scenario)]``), run at once; ``opts`` apply to every robot (their namespace aside; no bag of
    their own: ``opts.bag`` is the one recorder's). :meth:`run` returns a :class:`RobotsResult`: a
    robot's fault ends that robot's session only and is named in ``errors``; Ctrl-C, SIGTERM or the
    recorder's loss stop every robot's graph the safe way and are named in ``stopped``.
    :class:`SessionError` only for what stops all of them before they run (a bad scenario, no domain)."""

    def __init__(self, robots: list[tuple[str, str]], opts: Options):
        check_layout(opts.layout)
        if not robots:
            raise SessionError("no robot given")
        self.robots, self.opts, self.bag, self.phase = robots, opts, opts.bag, Phase.CHECKED
        self.scenarios = {}
        for name, ref in robots:        # every robot's scenario is checked before any graph starts
            try:
                self.scenarios[name] = scenario_of(ref, opts.overrides, namespace_key(name))[0]
            except (SessionError, S.ScenarioError) as e:
                raise SessionError(f"robot {name}: {e}") from None
        self.domain = self.work = self.procs = self.ctx = self.watch = self.executor = None
        self.stop = threading.Event()
        self.threads, self.results, self.errors, self.reports = {}, {}, {}, {}
        # set by each robot's thread as its last act: waited on instead of Thread.join, which a signal
        # interrupting it can leave believing a live thread has ended (CPython 3.11)
        self.ended: dict[str, threading.Event] = {}
        self.keep_logs, self.stopped = True, None
        self.recorder = SharedRecorder(opts.bag, self.scenarios, opts.mode) if opts.bag else None
        # one live view for all of them (``opts.view``), in the root namespace as the recorder is
        self.view = SharedLiveView(opts.view, [n for n, _ in robots]) if opts.view is not None else None

    def run(self) -> RobotsResult:
        self.domain = Domain.take(self.opts.domain_id, self.opts.priority, announce=not self.opts.quiet)
        self.phase = Phase.DOMAIN
        try:
            self.start_processes()
            self.trials()
            return self.results_of()
        finally:
            self.take_down()

    def start_processes(self) -> None:
        """The working directory, the recorder (each robot's scenario stored in the bag as a record of
        its own) and the watcher of its counts in the root namespace."""
        try:
            self.work = Path(tempfile.mkdtemp(prefix="rehab-robots-", dir=self.opts.tmp_dir))
        except OSError as e:
            raise SessionError(f"no working directory for the session: {e}") from None
        dom = self.domain.id
        clean_stale_shm()
        self.procs = Processes(self.work, environment.session_env(dom, str(self.work / "log")),
                               keep_fds=(domains.domain_lock_fd(dom),), priority=self.opts.priority,
                               deadline_s=self.opts.timeout + DRAIN_MAX_S + GUARD_GRACE_S)
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=dom)
        # the recorder's counts, heard in the root namespace (the recorder's own)
        self.watch = SessionSupervisor(trials=1, with_recorder=bool(self.bag), mode=self.opts.mode, context=self.ctx,
                                       robots=tuple("/" + n for n, _ in self.robots))
        self.executor = runner.make_executor(self.ctx)
        self.executor.add_node(self.watch)
        if self.recorder is not None:
            self.recorder.start(self)
        if self.view is not None:
            self.view.start(self)
        self.phase = Phase.PROCESSES

    def spin(self) -> None:
        self.executor.spin_once(timeout_sec=0.05)

    def _one(self, name: str, ref: str) -> None:
        """A robot's session, in its thread: its result or its error kept, what its nodes said they sent too."""
        member = Member("/" + topics.RECORDER_STATUS if self.bag else None, self.stop,
                        tuple("/" + n for n, _ in self.robots), self.procs if self.bag else None)
        self.reports[name] = {}
        s = None
        try:
            opts = Options(**(vars(self.opts) | {"namespace": name, "bag": None, "view": None,
                                                 "domain_id": self.domain.id, "tmp_dir": str(self.work)}))
            s = Session(ref, opts, member)
            self.results[name] = s.run().to_json()
        except VerdictError as e:
            self.results[name], self.errors[name] = e.result, str(e)
        except (SessionError, S.ScenarioError) as e:
            self.errors[name] = str(e)
        except Exception as e:          # a thread's traceback would reach no one: the session says it
            self.errors[name] = f"{type(e).__name__}: {e}"
        finally:
            if s is not None and s.sup is not None:
                self.reports[name] = {"nodes": s.final_nodes, "way_down": s.way_down}
            self.ended[name].set()

    def trials(self) -> None:
        """Every robot's session at once, until each has ended (or the recorder is lost, or a signal
        stops them all); then each robot's graph taken down the safe way (a no-op once they ended)."""
        try:
            for name, ref in self.robots:
                self.ended[name] = threading.Event()
                self.threads[name] = threading.Thread(target=self._one, args=(name, ref), name=f"robot {name}")
                self.threads[name].start()
            while not self._all_ended(0.05):
                self.spin()
                self.procs.raise_if_starved()
                if self.recorder is not None:
                    self.recorder.poll(self)
                if self.view is not None:
                    self.view.poll(self)
        except SessionError as e:
            self.stopped = str(e)
        finally:
            self.stop.set()
            while True:                         # each robot bounds its own way down
                try:
                    if self._all_ended(0.1):
                        break
                except SessionError as e:       # a second Ctrl-C: the graphs are on their way down already
                    self.stopped = self.stopped or str(e)
            for t in self.threads.values():     # every thread has said it ended: these return at once
                t.join()
        self.phase = Phase.TRIALS

    def _all_ended(self, wait_s: float) -> bool:
        """Whether every robot's thread has ended, waiting up to ``wait_s`` for the first that has not."""
        pending = [e for e in self.ended.values() if not e.is_set()]
        return not pending or (pending[0].wait(wait_s) and all(e.is_set() for e in self.ended.values()))

    def results_of(self) -> RobotsResult:
        order = [n for n, _ in self.robots]
        result = RobotsResult(robots={n: self.results[n] for n in order if n in self.results},
                              errors={n: self.errors[n] for n in order if n in self.errors},
                              mode=self.opts.mode, layout=self.opts.layout, domain_id=self.domain.id,
                              partition=self.domain.partition, stopped=self.stopped)
        if self.recorder is not None:
            self.recorder.stop(self, result)
        if self.view is not None:
            self.view.stop(self, result)
        if self.opts.priority is not None and (guard := self.procs.close_guard()) is not None:
            result.realtime_guard = guard       # (None: no process of these ran at real-time priority)
            if guard["verdict"]:
                result.errors["realtime_guard"] = guard["verdict"]
        if not self.stopped and not result.errors and all(c["ok"] for c in (result.bag_check or {}).values()):
            self.keep_logs = False
        else:
            result.logs = str(self.work)
        self.phase = Phase.RESULTS
        return result

    def take_down(self) -> None:
        self.phase = Phase.TAKE_DOWN
        self.stop.set()
        try:
            if self.recorder is not None:
                self.recorder.take_down(self)
            if self.procs is not None:
                self.procs.close()
        finally:
            if self.watch is not None:
                try:
                    teardown(self.executor, [self.watch], {"domain": self.domain.id}, alone_within=5.0)
                except Exception as e:
                    print(f"warning: supervisor teardown: {e!r}", file=sys.stderr)
            if self.ctx is not None:
                self.ctx.try_shutdown()
            self.domain.release()
            if not self.keep_logs:
                shutil.rmtree(self.work, ignore_errors=True)
            self.phase = Phase.DONE
