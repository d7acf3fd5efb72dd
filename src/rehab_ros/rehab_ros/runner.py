"""Spin one or more graph nodes until they are done or one fails (the Jazzy ``main()`` idiom)."""
from __future__ import annotations

import contextlib
import faulthandler
import signal
import sys
import traceback

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.task import Future
from rclpy.exceptions import InvalidParameterValueException
from rclpy.executors import ExternalShutdownException


def make_executor(context=None):
    """The EventsExecutor (several times faster than SingleThreaded here; STACK.md)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def unacknowledged(node) -> list[str]:
    """Topics of ``node``'s publishers with messages not yet acknowledged by every matched reader."""
    return [p.topic_name for p in node.publishers if not p.wait_for_all_acked(Duration(seconds=0))]


def spin_until_done(executor, nodes, context=None, deadline_s: float | None = None) -> int:
    """Spin until every graph node is done (exit 0) or any has failed (exit 1), then linger.

    Lingering (bounded by each node's ``graph.linger``) keeps the writers alive until their messages
    are acknowledged, so the last trial summary reaches the session and the recorder.
    ``deadline_s`` (wall seconds, steady clock) bounds the whole spin: past it, ``TimeoutError``.
    The executor spins in C++ until a 20 ms steady timer sees the end: no Python per event (and not
    ``executor.spin()``: rclpy 7.1.6's EventsExecutor busy-loops there, runs no timers and ignores
    SIGTERM). Nodes without ``done`` (the recorder) spin until shutdown.
    """
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    t0 = steady.now().nanoseconds
    give_up = None if deadline_s is None else t0 + int(deadline_s * 1e9)
    state = {"code": None, "linger_until": None}
    finished = Future()

    def check():
        now = steady.now().nanoseconds
        if give_up is not None and now > give_up:
            finished.set_result("timeout")
            return
        if state["code"] is None:
            if any(getattr(n, "error", None) for n in nodes):
                state["code"] = 1
            elif all(getattr(n, "done", False) for n in nodes):
                state["code"] = 0
            if state["code"] is None:
                return
            linger = max((getattr(n, "linger_s", 0.0) for n in nodes), default=0.0)
            state["linger_until"] = now + int(linger * 1e9)
        if all(n.settled() for n in nodes if hasattr(n, "settled")):
            finished.set_result("settled")
        elif now > state["linger_until"]:
            for n in nodes:
                left = n.unsettled() if hasattr(n, "unsettled") else []
                if left:
                    n.get_logger().warning("graph.linger elapsed before every message was acknowledged: "
                                           + "; ".join(left))
            finished.set_result("linger elapsed")

    timer = nodes[0].create_timer(0.02, check, clock=steady)
    try:
        while rclpy.ok(context=context) and not finished.done():
            executor.spin_until_future_complete(finished, timeout_sec=1.0)
    finally:
        nodes[0].destroy_timer(timer)
    if finished.done() and finished.result() == "timeout":
        raise TimeoutError(f"the graph did not finish within {deadline_s} s")
    return 0 if state["code"] is None else state["code"]


def run(factories, args=None, executor_for=None) -> int:
    """``main()`` of an executable hosting the nodes built by ``factories`` (callables → Node).

    ``kill -USR1 <pid>`` prints the Python stack of every thread to stderr, even while the main
    thread is blocked in C (the session uses it on a process that does not stop).
    """
    faulthandler.register(signal.SIGUSR1, all_threads=True)
    rclpy.init(args=args)
    nodes, code, executor = [], 0, None
    try:
        for f in factories:            # one by one: a failing constructor leaves the others to destroy
            nodes.append(f())
        executor = executor_for(nodes) if executor_for else make_executor()
        for n in nodes:
            executor.add_node(n)
        code = spin_until_done(executor, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # a bad parameter file: say why, exit non-zero (with the trace if it is a bug)
        if not isinstance(e, (ValueError, InvalidParameterValueException)):
            traceback.print_exc()
        print(f"error: {e}", file=sys.stderr)
        code = 2
    finally:
        teardown(executor, nodes)
        rclpy.try_shutdown()
    return code


def teardown(executor, nodes, context=None) -> None:
    """Stop ``executor`` (it releases every callback and in-use handle), then destroy ``nodes``:
    in this order the entities go while the context is up, not later from the executor's destructor.

    The destruction of the process's DDS participant (with its last node) waits its turn among the
    processes of the domain on this machine: see :func:`participant_teardown_turn`.
    """
    if executor is not None:
        if not executor.shutdown(timeout_sec=10.0):
            print("warning: the executor did not stop within 10 s", file=sys.stderr)
    with participant_teardown_turn(nodes, context):
        for n in nodes:
            n.destroy_node()


#: bounds of the wait for a turn to destroy a participant (wall seconds)
TURN_LOCK_S, TURN_DEPART_S, TURN_MARGIN_S = 15.0, 3.0, 0.1


@contextlib.contextmanager
def participant_teardown_turn(nodes, context=None):
    """Hold this domain's teardown lock (an flock on this machine) while the body destroys the
    process's DDS participant, having waited until the previous holder has left the graph.

    Why: Fast DDS 2.14.5 as these wheels build it can spin forever in the first step of destroying
    a participant, ``DomainParticipant::set_listener(nullptr)``, when a discovery callback is
    running at that moment: built without ``pthread_cond_clockwait``, its unbounded wait returns at
    once without releasing the lock that the callback needs to finish, and loops. Discovery
    callbacks run when another participant of the domain changes, as when all of a graph's
    processes exit together at the end of a session. One at a time, each after its predecessor's
    departure has reached it, no callback is in flight. Bounded: past ``TURN_LOCK_S`` or
    ``TURN_DEPART_S`` it goes ahead and says so on stderr.
    """
    import fcntl
    import json
    import os
    import time
    from . import session
    if not nodes:
        yield
        return
    ctx = context if context is not None else nodes[0].context
    try:
        domain = ctx.get_domain_id()
    except Exception:             # a context already shut down (SIGTERM)
        domain = int(os.environ.get("ROS_DOMAIN_ID", "0") or 0)
    path = session.lock_dir() / f"{domain}.teardown"
    mine = []
    for n in nodes:
        try:
            mine.append(n.get_fully_qualified_name())
        except Exception:         # destroyed already
            pass
    f = open(path, "a+")
    try:
        end = time.monotonic() + TURN_LOCK_S
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except OSError:
                if time.monotonic() > end:
                    print(f"warning: {path} still locked after {TURN_LOCK_S} s; destroying the participant "
                          "anyway", file=sys.stderr)
                    break
                time.sleep(0.005)
        f.seek(0)
        try:
            prev = json.loads(f.read() or "{}")
        except ValueError:
            prev = {}
        left = set(prev.get("nodes", ())) - set(mine) if prev.get("pid") != os.getpid() else set()
        end = time.monotonic() + TURN_DEPART_S
        while left:
            try:
                seen = {ns.rstrip("/") + "/" + name for name, ns in nodes[0].get_node_names_and_namespaces()}
            except Exception:     # no graph to look at after a shutdown: a margin is all we can give
                seen = set()
            if not left & seen:
                time.sleep(TURN_MARGIN_S)   # its participant's removal comes a callback after its nodes'
                break
            if time.monotonic() > end:
                print(f"warning: the nodes {sorted(left & seen)} of pid {prev.get('pid')} were still in the graph "
                      f"after {TURN_DEPART_S} s; destroying the participant anyway", file=sys.stderr)
                break
            time.sleep(0.01)
        f.seek(0)
        f.truncate()
        f.write(json.dumps({"pid": os.getpid(), "nodes": mine}))
        f.flush()
        yield
    finally:
        f.close()       # releases the lock
def run_composed(prog: str, description: str, lookup, default: str, args=None) -> int:
    """``main()`` of an executable composing nodes named by ``--nodes a,b`` (``lookup(name)`` gives
    the node class or raises ValueError naming the known ones); ROS arguments go to every node."""
    import argparse
    argv = sys.argv if args is None else args
    ap = argparse.ArgumentParser(prog=prog, description=description)
    ap.add_argument("--nodes", default=default, help=f"comma-separated node names (default {default})")
    a = ap.parse_args(rclpy.utilities.remove_ros_args(argv)[1:])
    try:
        factories = [lookup(n.strip()) for n in a.nodes.split(",") if n.strip()]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return run(factories, argv)
