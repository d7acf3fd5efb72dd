"""Spin one or more graph nodes until they are done or one fails (the Jazzy ``main()`` idiom)."""
from __future__ import annotations

import contextlib
import fcntl
import faulthandler
import json
import os
import signal
import sys
import time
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
    nodes, code, executor, identity = [], 0, None, None
    try:
        for f in factories:            # one by one: a failing constructor leaves the others to destroy
            nodes.append(f())
        identity = participant_identity(nodes)      # readable now, not after a SIGTERM
        executor = executor_for(nodes) if executor_for else make_executor()
        for n in nodes:
            executor.add_node(n)
        code = spin_until_done(executor, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # a bad parameter file: say why, exit non-zero (with the trace if it is a bug)
        if not (nodes and not rclpy.ok()):     # else: a signal shut the context down mid-callback: a stop
            if not isinstance(e, (ValueError, InvalidParameterValueException)):
                traceback.print_exc()
            print(f"error: {e}", file=sys.stderr)
            code = 2
    finally:
        teardown(executor, nodes, identity, exit_on_hang=True)
        rclpy.try_shutdown()
    return code


def teardown(executor, nodes, identity: dict | None = None, exit_on_hang: bool = False) -> None:
    """Stop ``executor`` (it releases every callback and in-use handle), then destroy ``nodes``:
    in this order the entities go while the context is up, not later from the executor's destructor.

    The destruction of the process's DDS participant (with its last node) waits its turn among the
    processes of the domain on this machine (:func:`participant_teardown_turn`). ``identity``: from
    :func:`participant_identity`, taken while the context was up (after SIGTERM it is not).
    ``exit_on_hang``: a destruction still going after ``TURN_DESTROY_S`` ends the process (an
    executable's choice; elsewhere the stack is printed and the wait goes on).
    """
    if executor is not None:
        if not executor.shutdown(timeout_sec=10.0):
            print("warning: the executor did not stop within 10 s", file=sys.stderr)
    with participant_teardown_turn(nodes, identity, exit_on_hang):
        for n in nodes:
            n.destroy_node()


#: bounds of a teardown turn (wall seconds): waiting for the lock, for the previous holder's
#: participant to leave this one's graph, the margin after it left, and destroying the participant
TURN_LOCK_S, TURN_DEPART_S, TURN_MARGIN_S, TURN_DESTROY_S = 15.0, 3.0, 0.05, 8.0


def participant_identity(nodes) -> dict:
    """``{"domain": id, "prefix": hex}`` of the DDS participant under ``nodes`` (the 12-byte GUID
    prefix its endpoints share), or the part of it that can still be read."""
    out: dict = {}
    for n in nodes:
        try:
            out.setdefault("domain", n.context.get_domain_id())
            me = (n.get_name(), n.get_namespace())
            for topic, _ in n.get_publisher_names_and_types_by_node(*me):
                for info in n.get_publishers_info_by_topic(topic):
                    if (info.node_name, info.node_namespace) == me:
                        out["prefix"] = bytes(info.endpoint_gid[:12]).hex()
                        return out
        except Exception:         # destroyed, or its context shut down
            continue
    return out


def _prefixes_in_graph(nodes) -> set | None:
    """GUID prefixes of every endpoint (hidden ones too) the first usable node sees; None if none can look."""
    for n in nodes:
        try:
            seen = set()
            for topic, _ in n.get_topic_names_and_types(no_demangle=True):
                for info in (n.get_publishers_info_by_topic(topic, no_mangle=True)
                             + n.get_subscriptions_info_by_topic(topic, no_mangle=True)):
                    seen.add(bytes(info.endpoint_gid[:12]).hex())
            return seen
        except Exception:
            continue
    return None


def _take_turn(nodes, me: dict):
    """Lock this domain's teardown turn, wait for the previous holder to be gone, record ``me``;
    returns the locked file (or None, having said why on stderr: then it goes ahead without one)."""
    from . import session
    domain = me.get("domain", os.environ.get("ROS_DOMAIN_ID") or 0)
    path = session.lock_dir() / f"{domain}.teardown"
    try:
        f = open(path, "a+")
    except OSError as e:
        print(f"warning: no teardown turn ({e}); destroying the participant anyway", file=sys.stderr)
        return None
    try:
        end = time.monotonic() + TURN_LOCK_S
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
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
        prev = prev if isinstance(prev, dict) else {}
        released = prev.get("released")
        # CLOCK_MONOTONIC is one clock for every process of the machine
        recent = not isinstance(released, (int, float)) or time.monotonic() - released < TURN_DEPART_S
        gone = prev.get("prefix")
        if recent and gone and gone != me.get("prefix"):
            end = time.monotonic() + TURN_DEPART_S
            while True:
                seen = _prefixes_in_graph(nodes)
                if seen is None:          # no graph to look at (after SIGTERM): a longer margin
                    time.sleep(10 * TURN_MARGIN_S)
                    break
                if gone not in seen:
                    time.sleep(TURN_MARGIN_S)     # its participant's own removal is the last callback
                    break
                if time.monotonic() > end:
                    print(f"warning: the participant {gone} of pid {prev.get('pid')} was still in the graph after "
                          f"{TURN_DEPART_S} s; destroying this one anyway", file=sys.stderr)
                    break
                time.sleep(0.005)
        elif recent and not gone and prev:
            time.sleep(10 * TURN_MARGIN_S)        # a predecessor that could not say who it was
        _record(f, me | {"pid": os.getpid()})
        return f
    except Exception as e:        # the turn is a workaround: never the reason a process cannot exit
        print(f"warning: teardown turn failed ({e!r}); destroying the participant anyway", file=sys.stderr)
        f.close()
        return None


def _record(f, what: dict) -> None:
    f.seek(0)
    f.truncate()
    f.write(json.dumps(what))
    f.flush()


@contextlib.contextmanager
def participant_teardown_turn(nodes, identity: dict | None = None, exit_on_hang: bool = False):
    """Hold this domain's teardown lock (an flock on this machine) while the body destroys the
    process's DDS participant, having waited until the previous holder's participant has left.

    Why: Fast DDS 2.14.5 as built for these wheels can spin forever in the first step of destroying
    a participant, ``DomainParticipant::set_listener(nullptr)``, when a discovery callback is
    running at that moment: built without ``pthread_cond_clockwait``, its unbounded wait returns at
    once without releasing the mutex the callback needs to finish, and loops. Discovery callbacks
    run when another participant of the domain changes, as when all of a graph's processes exit
    together at the end of a session. One at a time, each after its predecessor's departure has
    reached it, none is in flight. Every wait is bounded (``TURN_*``; past one it goes ahead and
    says so on stderr), and a destruction still going after ``TURN_DESTROY_S`` prints the Python
    stack to stderr (and with ``exit_on_hang`` ends the process, releasing the lock).
    """
    if not nodes:
        yield
        return
    me = dict(identity or {})
    if "prefix" not in me:          # not taken earlier (run() takes it before a SIGTERM can come)
        me = participant_identity(nodes) | me
    f = _take_turn(nodes, me)
    faulthandler.dump_traceback_later(TURN_DESTROY_S, exit=exit_on_hang)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        if f is not None:
            try:
                _record(f, me | {"pid": os.getpid(), "released": time.monotonic()})
            except OSError:
                pass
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
