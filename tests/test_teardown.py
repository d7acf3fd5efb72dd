"""The processes of a domain destroy their DDS participants one at a time (runner.teardown): the
workaround for the Fast DDS 2.14.5 spin in ``set_listener(nullptr)`` when a discovery callback is in
flight (see runner.participant_teardown_turn; ``./rehab bench teardown`` measures the hang rate)."""
from __future__ import annotations

import fcntl
import json
import os
import threading
import time

import rclpy
from rclpy.node import Node

from rehab_ros import runner, session


def record(domain: int) -> dict:
    return json.loads((session.lock_dir() / f"{domain}.teardown").read_text() or "{}")


def start_teardown(node, context) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def go():
        out["t0"] = time.monotonic()
        runner.teardown(None, [node], context)
        out["t1"] = time.monotonic()
    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t, out


def test_a_participant_waits_for_the_domain_teardown_lock(ros, ros_domain, capfd):
    node = Node("td_a", context=ros.context)
    holder = open(session.lock_dir() / f"{ros_domain}.teardown", "a+")
    fcntl.flock(holder, fcntl.LOCK_EX)            # another process destroying its participant
    try:
        t, out = start_teardown(node, ros.context)
        t.join(0.5)
        assert t.is_alive(), "destroyed its participant while another process held the turn"
    finally:
        holder.close()
    t.join(10)
    assert not t.is_alive() and "t1" in out
    assert record(ros_domain) == {"pid": os.getpid(), "nodes": ["/td_a"]}
    assert "warning" not in capfd.readouterr().err


def test_a_participant_waits_until_its_predecessor_has_left_the_graph(ros, ros_domain, capfd):
    ghost_ctx = rclpy.Context()
    rclpy.init(context=ghost_ctx, domain_id=ros_domain)
    ghost = Node("ghost", context=ghost_ctx)
    node = Node("td_b", context=ros.context)
    end = time.monotonic() + 10
    while ("ghost", "/") not in node.get_node_names_and_namespaces():
        assert time.monotonic() < end, "the ghost node never appeared in the graph"
        time.sleep(0.01)
    # the previous holder of the turn: a process whose node is still in the graph
    (session.lock_dir() / f"{ros_domain}.teardown").write_text(json.dumps({"pid": 1, "nodes": ["/ghost"]}))
    t, out = start_teardown(node, ros.context)
    try:
        t.join(0.5)
        assert t.is_alive(), "destroyed its participant before its predecessor had left"
    finally:
        gone = time.monotonic()
        ghost.destroy_node()
        ghost_ctx.try_shutdown()
    t.join(10)
    assert not t.is_alive()
    # it went on when the ghost left, not at the bound of its wait
    assert out["t1"] - gone < runner.TURN_DEPART_S - 0.5, out["t1"] - gone
    assert record(ros_domain)["nodes"] == ["/td_b"]
    assert "warning" not in capfd.readouterr().err
