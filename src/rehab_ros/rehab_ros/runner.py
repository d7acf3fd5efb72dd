"""Spin one or more graph nodes until they are done or one fails (the Jazzy ``main()`` idiom)."""
from __future__ import annotations

import sys

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException


def make_executor(context=None):
    """The EventsExecutor (several times faster than SingleThreaded here; STACK.md)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until_done(executor, nodes, context=None, timeout_sec: float = 0.1, deadline_s: float | None = None) -> int:
    """Spin until every graph node is done (exit 0) or any has failed (exit 1), then linger.

    Lingering (bounded by each node's ``graph.linger``) keeps the writers alive until their messages
    are acknowledged, so the last trial summary reaches the session and the recorder.
    ``deadline_s`` (wall seconds, steady clock) bounds the whole spin: past it, ``TimeoutError``.
    """
    code = None
    deadline = None
    steady = Clock(clock_type=ClockType.STEADY_TIME)
    give_up = None if deadline_s is None else steady.now().nanoseconds + int(deadline_s * 1e9)
    while rclpy.ok(context=context):
        if give_up is not None and steady.now().nanoseconds > give_up:
            raise TimeoutError(f"the graph did not finish within {deadline_s} s")
        if code is None:
            if any(getattr(n, "error", None) for n in nodes):
                code = 1
            elif all(getattr(n, "done", False) for n in nodes):
                code = 0
            if code is not None:
                linger = max((n.values["graph.linger"] for n in nodes if hasattr(n, "values")), default=0.0)
                deadline = steady.now().nanoseconds + int(linger * 1e9)
        if code is not None:
            if all(n.settled() for n in nodes if hasattr(n, "settled")):
                return code
            if steady.now().nanoseconds > deadline:
                for n in nodes:
                    if hasattr(n, "settled") and not n.settled():
                        n.get_logger().warning("graph.linger elapsed before every message was acknowledged: "
                                               + "; ".join(n.unsettled()))
                return code
        executor.spin_once(timeout_sec=timeout_sec if code is None else 0.02)
    return 0 if code is None else code


def run(factories, args=None) -> int:
    """``main()`` of an executable hosting the nodes built by ``factories`` (callables → Node)."""
    rclpy.init(args=args)
    nodes, code = [], 0
    try:
        nodes = [f() for f in factories]
        executor = make_executor()
        for n in nodes:
            executor.add_node(n)
        code = spin_until_done(executor, nodes)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except Exception as e:  # a bad parameter file: say why, exit non-zero
        print(f"error: {e}", file=sys.stderr)
        code = 2
    finally:
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return code
