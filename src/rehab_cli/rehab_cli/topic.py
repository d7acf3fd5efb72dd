"""``./rehab topic list|echo|pub``: the running graph's topics, where ros2cli is not installed.

    ./rehab topic list [--domain N]
    ./rehab topic echo TOPIC [--count N] [--timeout S] [--domain N]
    ./rehab topic pub TOPIC TYPE [VALUES] [--times N] [--rate HZ] [--domain N]

The graph is the one running ``./rehab session`` of this machine unless ``--domain`` names another
(:mod:`rehab_cli.target`). ``echo`` subscribes with the QoS the topic's publishers offer (a transient-local
publisher's history arrives too) and prints each message as YAML, typed by the topic's own type; ``pub``
builds a message of ``TYPE`` (``pkg/msg/Type``) from ``VALUES`` (a YAML mapping: ``'{data: true}'``),
publishes it with the durability its subscribers ask for, once each ``1 / rate`` s, ``times`` times.
"""
from __future__ import annotations

import argparse
import math
import sys
import time

import rclpy
import yaml
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from rehab_runtime import msgs

from . import target


class ToolError(RuntimeError):
    """What a tool cannot do, in one line."""


def plain(x):
    """A message as nested dicts and lists of Python scalars (what YAML prints)."""
    if hasattr(x, "get_fields_and_field_types"):
        return {k: plain(getattr(x, k)) for k in x.get_fields_and_field_types()}
    if isinstance(x, (bytes, bytearray)):
        return list(x)
    if isinstance(x, (str, bool, int, float)) or x is None:
        return x
    if hasattr(x, "tolist"):
        return x.tolist()
    if isinstance(x, (list, tuple)) or hasattr(x, "__iter__"):
        return [plain(v) for v in x]
    return x


def fill(msg, values: dict, where: str = ""):
    """Set ``msg``'s fields from ``values`` (nested mappings for nested messages); :class:`ToolError`
    naming a field the type does not have or a value it does not take."""
    if not isinstance(values, dict):
        raise ToolError(f"{where or 'VALUES'}: expected a mapping of field names, got {str(values)[:60]!r}")
    fields = msg.get_fields_and_field_types()
    for key, value in values.items():
        name = f"{where}.{key}" if where else str(key)
        if key not in fields:
            raise ToolError(f"{type(msg).__name__} has no field {name!r} (it has: {', '.join(fields)})")
        current = getattr(msg, key)
        if hasattr(current, "get_fields_and_field_types"):
            fill(current, value, name)
            continue
        try:
            setattr(msg, key, value)
        except (TypeError, ValueError, AssertionError) as e:
            raise ToolError(f"field {name!r} ({fields[key]}): {' '.join(str(e).split())[:120]}") from None
    return msg


def _node(domain: int, name: str):
    target.enter(domain)
    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    node = Node(name, context=ctx, start_parameter_services=False)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    return ctx, node, ex


def _spin_for(ex, seconds: float, until=lambda: False) -> bool:
    """Spin up to ``seconds`` (wall) or until ``until()``; returns whether ``until()`` held."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        if until():
            return True
        ex.spin_once(timeout_sec=0.05)
    return until()


def _type_of(node, ex, topic: str, timeout: float) -> str:
    found: dict = {}

    def look():
        found.update({t: ts for t, ts in node.get_topic_names_and_types()})
        return topic in found and node.count_publishers(topic) > 0

    if not _spin_for(ex, timeout, look):
        raise ToolError(f"no publisher of {topic} on domain {target_domain(node)} within {timeout:g} s")
    types = found[topic]
    if len(types) != 1:
        raise ToolError(f"{topic} is published with {len(types)} types ({', '.join(types)})")
    return types[0]


def target_domain(node) -> str:
    return str(node.context.get_domain_id())


def cmd_list(node, ex, a) -> int:
    _spin_for(ex, a.wait)
    rows = [(t, ", ".join(ts), node.count_publishers(t), node.count_subscribers(t))
            for t, ts in sorted(node.get_topic_names_and_types())]
    width = max([len(r[0]) for r in rows] + [5])
    print(f"{'topic':<{width}}  {'publishers':>10}  {'subscribers':>11}  type")
    for t, ts, p, s in rows:
        print(f"{t:<{width}}  {p:>10}  {s:>11}  {ts}")
    return 0


def _echo_qos(node, topic: str) -> QoSProfile:
    """What the topic's publishers offer: reliable if all are, transient local if any is (its history)."""
    infos = node.get_publishers_info_by_topic(topic)
    reliable = all(i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in infos)
    latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def cmd_echo(node, ex, a) -> int:
    type_name = _type_of(node, ex, a.topic, a.timeout)
    cls = msgs.message_class(type_name)
    if cls is None:
        raise ToolError(f"{a.topic}'s type {type_name} is not installed here")
    got = []

    def show(m):
        got.append(m)
        if not a.count or len(got) <= a.count:
            print(yaml.safe_dump(plain(m), sort_keys=False, width=120).rstrip() + "\n---", flush=True)

    node.create_subscription(cls, a.topic, show, _echo_qos(node, a.topic))
    done = (lambda: len(got) >= a.count) if a.count else (lambda: False)
    _spin_for(ex, a.timeout if a.count else math.inf, done)
    if a.count and len(got) < a.count:
        raise ToolError(f"{len(got)} of {a.count} messages on {a.topic} within {a.timeout:g} s")
    return 0


def cmd_pub(node, ex, a) -> int:
    cls = msgs.message_class(a.type)
    if cls is None:
        raise ToolError(f"no message type {a.type!r} here (pkg/msg/Type, e.g. std_msgs/msg/Bool)")
    try:
        values = yaml.safe_load(a.values) if a.values else {}
    except yaml.YAMLError as e:
        raise ToolError(f"VALUES is not YAML: {' '.join(str(e).split())[:120]}") from None
    msg = fill(cls(), values or {})
    _spin_for(ex, a.wait, lambda: node.count_subscribers(a.topic) > 0)
    infos = node.get_subscriptions_info_by_topic(a.topic)
    if not infos:
        raise ToolError(f"nobody subscribes to {a.topic} on domain {target_domain(node)} (waited {a.wait:g} s)")
    latched = any(i.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL for i in infos)
    pub = node.create_publisher(cls, a.topic, QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE))
    _spin_for(ex, a.wait, lambda: pub.get_subscription_count() >= len(infos))
    for k in range(a.times):
        pub.publish(msg)
        print(f"published {a.type} on {a.topic} ({k + 1}/{a.times})", flush=True)
        _spin_for(ex, 1.0 / a.rate if k + 1 < a.times else 0.2)
    return 0


def _positive(text):
    v = float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return v


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab topic", description="the running graph's topics")
    ap.add_argument("--domain", type=int, default=None, help="ROS_DOMAIN_ID (default: the running session's)")
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("list", help="topics, their types and endpoint counts")
    s.add_argument("--wait", type=_positive, default=1.5, help="discovery time, s")
    s = sub.add_parser("echo", help="print a topic's messages as YAML")
    s.add_argument("topic")
    s.add_argument("--count", type=int, default=0, help="stop after N messages (0: until Ctrl-C)")
    s.add_argument("--timeout", type=_positive, default=10.0, help="longest wait for the topic and --count, s")
    s = sub.add_parser("pub", help="publish a message")
    s.add_argument("topic")
    s.add_argument("type", help="pkg/msg/Type, e.g. std_msgs/msg/Bool")
    s.add_argument("values", nargs="?", default="", help="a YAML mapping, e.g. '{data: true}'")
    s.add_argument("--times", type=int, default=1)
    s.add_argument("--rate", type=_positive, default=1.0, help="Hz, with --times > 1")
    s.add_argument("--wait", type=_positive, default=3.0, help="longest wait for subscribers, s")
    return run_tool(ap.parse_args(argv), "rehab_topic", {"list": cmd_list, "echo": cmd_echo, "pub": cmd_pub})


def run_tool(a, name: str, commands: dict, interrupted: int = 0) -> int:
    """Run ``commands[a.cmd](node, executor, a)`` on the target graph's domain (``a.domain``); a
    :class:`ToolError` or no session is one line and exit 2; Ctrl-C exits ``interrupted``."""
    ctx = None
    try:
        ctx, node, ex = _node(target.choose_domain(a.domain), f"{name}_{a.cmd}")
        return commands[a.cmd](node, ex, a)
    except (target.NoSession, ToolError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return interrupted
    finally:
        if ctx is not None:
            ctx.try_shutdown()


if __name__ == "__main__":
    sys.exit(main())
