"""Spin one or more graph nodes until they are done or one fails (the Jazzy ``main()`` idiom)."""
from __future__ import annotations

import argparse
import ctypes
import faulthandler
import gc
import os
import signal
import sys
import traceback

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future
from rclpy.utilities import remove_ros_args

from . import rosparams
from .rclpy_compat import RCLError
from .teardown import participant_identity, teardown


def make_executor(context=None):
    """The EventsExecutor, the fastest of rclpy 7.1.6's executors here (README: benchmarks)."""
    return EventsExecutor(context=context)


def unacknowledged(node) -> list[str]:
    """Topics of ``node``'s publishers with messages not yet acknowledged by every matched reader."""
    return [p.topic_name for p in node.publishers if not p.wait_for_all_acked(Duration(seconds=0))]


#: the signal that asked this process to stop (SIGINT, SIGTERM), once one has: see :func:`run`. The
#: runner's own: it passes the stop on to each node (``node.request_stop(signal)``); nodes never read it
_stop = {"signal": None, "spinning": False}


def _request_stop(signum, frame) -> None:
    """SIGINT/SIGTERM: ask the spin to stop (before it runs, as while nodes are built: interrupt at
    once). A further one is ignored: the stop is bounded already (``graph.linger``, the teardown
    turn), and interrupting it would lose what it still has to do (the recorder's bag footer;
    measured: a process that got SIGTERM twice when its session was killed)."""
    if _stop["signal"] is None:
        _stop["signal"] = signal.Signals(signum).name
        if not _stop["spinning"]:
            raise KeyboardInterrupt



def spin_until_done(executor, nodes, context=None, deadline_s: float | None = None) -> int:
    """Spin until every graph node is done (exit 0) or any has failed (exit 1), then linger.

    Lingering (bounded by each node's ``graph.linger``) keeps the writers alive until their messages
    are acknowledged, so the last trial summary reaches the session and the recorder.
    ``deadline_s`` (wall seconds, steady clock) bounds the whole spin: past it, ``TimeoutError``.
    The executor spins in C++ until a 20 ms steady timer sees the end: no Python per event (and not
    ``executor.spin()``: rclpy 7.1.6's EventsExecutor busy-loops there, runs no timers and ignores
    SIGTERM). Nodes without ``done`` (the recorder) spin until shutdown.

    A stop asked by SIGINT or SIGTERM (:func:`run` installs the handlers) ends the spin the same
    way: each node is asked to stop first (``node.request_stop(signal name)``) (the controller sends its protective stop), with the
    context still up, so those last messages go out and are acknowledged; exit 0.
    """
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    t0 = steady.now().nanoseconds
    give_up = None if deadline_s is None else t0 + int(deadline_s * 1e9)
    state = {"code": None, "linger_until": None}
    finished = Future()

    def linger_from(now):
        linger = max((getattr(n, "linger_s", 0.0) for n in nodes), default=0.0)
        state["linger_until"] = now + int(linger * 1e9)

    def check():
        now = steady.now().nanoseconds
        if give_up is not None and now > give_up:
            finished.set_result("timeout")
            return
        if _stop["signal"] is not None and not state.get("hooked"):
            state["hooked"] = True         # once, lingering after an error too (its node still holds the robot)
            for n in nodes:
                ask = getattr(n, "request_stop", None)
                if ask is not None:
                    ask(_stop["signal"])
            if state["code"] is None:
                state["code"] = 0
            linger_from(now)
        if state["code"] is None:
            if any(getattr(n, "error", None) for n in nodes):
                state["code"] = 1
            elif all(getattr(n, "done", False) for n in nodes):
                state["code"] = 0
            if state["code"] is None:
                return
            linger_from(now)
        # stopped by a signal, a node is not done: it has only its last messages to see acknowledged
        stopping = _stop["signal"] is not None
        if all((not n.unsettled()) if stopping else n.settled() for n in nodes if hasattr(n, "settled")):
            finished.set_result("settled")
        elif now > state["linger_until"]:
            for n in nodes:
                left = n.unsettled() if hasattr(n, "unsettled") else []
                if left:
                    n.get_logger().warning("graph.linger elapsed before every message was acknowledged: "
                                           + "; ".join(left))
            finished.set_result("linger elapsed")

    timer = nodes[0].create_timer(0.02, check, clock=steady)
    _stop["spinning"] = True
    try:
        while rclpy.ok(context=context) and not finished.done():
            executor.spin_until_future_complete(finished, timeout_sec=1.0)
    finally:
        nodes[0].destroy_timer(timer)
    if finished.done() and finished.result() == "timeout":
        raise TimeoutError(f"the graph did not finish within {deadline_s} s")
    return 0 if state["code"] is None else state["code"]


#: wall seconds a process may take from its nodes' teardown to its exit before it counts as hung
EXIT_S = 20.0

#: set by a session (or benchmark) in its processes' environment: its pid, whose death stops them
PARENT_ENV = "REHAB_PARENT_PID"
_PR_SET_PDEATHSIG = 1


def die_with_parent() -> None:
    """In a process a session started (``REHAB_PARENT_PID`` set): SIGTERM this process when that
    parent dies, however it dies (SIGKILL too), so that no node outlives its session (Linux
    ``prctl(PR_SET_PDEATHSIG)``). SIGTERM stops a node as usual: its last messages, then exit."""
    parent = os.environ.get(PARENT_ENV)
    if not parent:
        return
    try:
        if ctypes.CDLL(None, use_errno=True).prctl(_PR_SET_PDEATHSIG, signal.SIGTERM, 0, 0, 0) != 0:
            raise OSError(ctypes.get_errno(), "prctl(PR_SET_PDEATHSIG) failed")
    except (OSError, AttributeError) as e:
        print(f"warning: this process will not stop with its session ({e})", file=sys.stderr)
        return
    if str(os.getppid()) != parent:         # the session died before prctl took effect
        os.kill(os.getpid(), signal.SIGTERM)


def _refused(e: RCLError) -> int:
    """rcl refused the command line: its reason on one line, exit 2."""
    print(f"error: {' '.join(str(e).split())}", file=sys.stderr)
    return 2


def run(factories, args=None, executor_for=None) -> int:
    """``main()`` of an executable hosting the nodes built by ``factories`` (callables → Node: a graph
    node's ``base.ByMode``, which builds the class of the node's ``graph.mode``).

    ``kill -USR1 <pid>`` prints the Python stack of every thread to stderr, even while the main
    thread is blocked in C (the session uses it on a process that does not stop).
    """
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    # our own SIGINT/SIGTERM handling: rclpy's would shut the context down under a running callback
    # (a publisher's "context is invalid", a FATAL line) before the last command could be sent
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _request_stop)
    die_with_parent()
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except RCLError as e:               # e.g. a --params-file rcl cannot read or parse
        return _refused(e)
    nodes, code, executor, identity = [], 0, None, None
    try:
        for f in factories:            # one by one: a failing constructor leaves the others to destroy
            nodes.append(f())
        rosparams.refuse_sections_for_no_node(sys.argv if args is None else args, nodes)
        identity = participant_identity(nodes)      # readable now, not after a SIGTERM
        if any(getattr(n, "mode", None) == "realtime" for n in nodes):
            gc.collect()      # real time: what was built so far is set aside for good, before any trial
            gc.freeze()
        executor = executor_for(nodes) if executor_for else make_executor()
        for n in nodes:
            executor.add_node(n)
        code = spin_until_done(executor, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # a bad parameter file: say why, exit non-zero (with the trace if it is a bug)
        if not (nodes and not rclpy.ok()):     # else: a signal shut the context down mid-callback: a stop
            if not isinstance(e, (ValueError, ParameterException)):
                traceback.print_exc()
            print(f"error: {e}", file=sys.stderr)
            code = 2
    finally:
        teardown(executor, nodes, identity, exit_on_hang=True)
        # what is left of a process that is ending (a signal's stop, or a session's process) has no reason
        # to take long: the context's shutdown, the interpreter's exit (it joins every non-daemon thread).
        # Past EXIT_S it has hung: it says where (every thread's stack) and exits 1
        if _stop["signal"] is not None or os.environ.get(PARENT_ENV):
            faulthandler.dump_traceback_later(EXIT_S, exit=True)
            # the faulthandler's watchdog ends before the C++ static destructors run (Fast DDS's):
            # SIGALRM at its default action ends a hang there
            signal.signal(signal.SIGALRM, signal.SIG_DFL)
            signal.alarm(int(EXIT_S) + 5)
        rclpy.try_shutdown()
        if _stop["signal"] is not None:
            # stopped by a signal, the process now exits: Python's finalization puts SIGINT/SIGTERM back
            # to their default (death: exit 130) while DDS still tears down; ignored ones stay ignored
            for sig in (signal.SIGINT, signal.SIGTERM):
                signal.signal(sig, signal.SIG_IGN)
    return code


def run_composed(prog: str, description: str, lookup, default: str, args=None) -> int:
    """``main()`` of an executable composing nodes named by ``--nodes a,b`` (``lookup(name)`` gives
    the node's factory or raises ValueError naming the known ones); ROS arguments go to every node."""
    argv = sys.argv if args is None else args
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--nodes", default=default, help=f"comma-separated node names (default {default})")
    try:
        own = remove_ros_args(argv)[1:]
    except RCLError as e:               # the ROS arguments do not parse (a --params-file rcl cannot read)
        return _refused(e)
    a = ap.parse_args(own)
    try:
        factories = [lookup(n.strip()) for n in a.nodes.split(",") if n.strip()]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run(factories, argv)
