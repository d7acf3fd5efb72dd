"""Plain key/values (``diagnostic_msgs/KeyValue``) for a node's counters and diagnostics: one key per
value, the value as text a person reads (no JSON in any message of the graph).

A nested dict is flattened into keys joined by ``:`` (ROS names and parameter names never hold one):
``{"rejected": {"/joint_states": 2}}`` → ``rejected:/joint_states = 2``; a list's items by index. The
text of a value: an integer or a float as Python writes it (a float keeps a ``.`` or an exponent, so
it reads back as a float, exactly), ``true``/``false``, ``""`` for None; an empty dict or list is
``{}`` or ``[]`` (so that it is still there). :func:`from_pairs` undoes it; a string that reads as a
number, a bool, ``""`` or an empty container comes back as one (a counter's text never does).
"""
from __future__ import annotations

import math
import re

from diagnostic_msgs.msg import KeyValue

SEP = ":"
_INT = re.compile(r"-?\d+\Z")
_FLOAT = re.compile(r"-?(\d+\.\d*|\d*\.\d+|\d+)(e[-+]?\d+)?\Z|-?inf\Z|nan\Z", re.IGNORECASE)


def text(value) -> str:
    """The plain text of a scalar (see the module's rules); a numpy scalar as the Python one it holds."""
    if hasattr(value, "dtype") and hasattr(value, "item"):
        value = value.item()
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return float.__repr__(value) if math.isfinite(value) else str(float(value))
    return str(value)


def value_of(s: str):
    """The value of a plain text: the inverse of :func:`text` (a string stays a string)."""
    if s == "":
        return None
    if s in ("true", "false"):
        return s == "true"
    if s in ("{}", "[]"):
        return {} if s == "{}" else []
    if _INT.match(s):
        return int(s)
    if _FLOAT.match(s):
        return float(s)
    return s


def flat(values: dict, prefix: str = "") -> list[tuple[str, str]]:
    """``[(key, text)]`` of a nested dict (lists by index), in its order."""
    out = []
    for k, v in values.items():
        key = f"{prefix}{k}"
        if isinstance(v, (dict, list, tuple)) and v:
            items = v if isinstance(v, dict) else {str(i): x for i, x in enumerate(v)}
            out += flat(items, key + SEP)
        elif isinstance(v, (dict, list, tuple)):
            out.append((key, "{}" if isinstance(v, dict) else "[]"))
        else:
            out.append((key, text(v)))
    return out


def to_pairs(values: dict) -> list:
    """``diagnostic_msgs/KeyValue`` items of ``values`` (see :func:`flat`)."""
    return [KeyValue(key=k, value=v) for k, v in flat(values)]


def _lists(node):
    if not isinstance(node, dict) or not node:
        return node
    node = {k: _lists(v) for k, v in node.items()}
    if all(k.isdigit() for k in node) and sorted(int(k) for k in node) == list(range(len(node))):
        return [node[str(i)] for i in range(len(node))]
    return node


def from_pairs(pairs) -> dict:
    """The nested dict of ``KeyValue`` items (rclpy's or a bag decoder's; or ``(key, text)`` tuples):
    the inverse of :func:`to_pairs`."""
    out: dict = {}
    for kv in pairs:
        key, s = (kv.key, kv.value) if hasattr(kv, "key") else kv
        *path, last = key.split(SEP)
        node = out
        for p in path:
            nxt = node.setdefault(p, {})
            if not isinstance(nxt, dict):          # a key both a value and a group: keep both readable
                nxt = node[p] = {"": nxt}
            node = nxt
        node[last] = value_of(s)
    return {k: _lists(v) for k, v in out.items()}
