"""Spin one or more graph nodes until they are done or one fails (the Jazzy ``main()`` idiom)."""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import ExternalShutdownException


def make_executor(context=None):
    """The EventsExecutor (several times faster than SingleThreaded here; STACK.md)."""
    from rclpy.experimental import EventsExecutor
    return EventsExecutor(context=context)


def spin_until_done(executor, nodes, context=None, timeout_sec: float = 0.1) -> int:
    """Spin until every graph node is done (exit 0) or any has failed (exit 1)."""
    while rclpy.ok(context=context):
        if any(getattr(n, "error", None) for n in nodes):
            return 1
        if all(getattr(n, "done", False) for n in nodes):
            return 0
        executor.spin_once(timeout_sec=timeout_sec)
    return 0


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
