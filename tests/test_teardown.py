"""The processes of a domain destroy their DDS participants one at a time (rehab_runtime.teardown): the
workaround for the Fast DDS 2.14.5 spin in ``set_listener(nullptr)`` when a discovery callback is in
flight (see teardown.participant_teardown_turn; ``./rehab perf teardown`` counts the hangs)."""
from __future__ import annotations

import fcntl
import json
import os
import threading
import time

import pytest
import rclpy
from rclpy.node import Node

from rehab_runtime import domains, teardown

from helpers import wait_until

pytestmark = [pytest.mark.ros, pytest.mark.alone]      # conftest: never beside another test


def turn_file(domain: int):
    return domains.lock_dir() / f"{domain}.teardown"


def record_destruction(node) -> list:
    """The monotonic times at which ``node.destroy_node`` is called (its participant goes with it)."""
    times: list = []
    destroy = node.destroy_node

    def recorded():
        times.append(time.monotonic())
        return destroy()
    node.destroy_node = recorded
    return times


def start_teardown(node, identity=None) -> tuple[threading.Thread, dict]:
    out: dict = {}

    def go():
        out["t0"] = time.monotonic()
        teardown.teardown(None, [node], identity)
        out["t1"] = time.monotonic()
    t = threading.Thread(target=go, daemon=True)
    t.start()
    return t, out


def test_the_identity_of_a_participant_is_its_guid_prefix(ros, ros_domain):
    a, b = Node("id_a", context=ros.context), Node("id_b", context=ros.context)
    other = rclpy.Context()
    rclpy.init(context=other, domain_id=ros_domain)
    c = Node("id_c", context=other)
    try:
        ia, ib, ic = (teardown.participant_identity([n]) for n in (a, b, c))
        assert ia["domain"] == ic["domain"] == ros_domain
        assert ia["prefix"] == ib["prefix"] != ic["prefix"]       # one participant per context
        assert len(bytes.fromhex(ia["prefix"])) == 12
    finally:
        for n in (a, b, c):
            n.destroy_node()
        other.try_shutdown()


def test_a_participant_waits_for_the_domain_teardown_lock(ros, ros_domain, capfd, monkeypatch):
    node = Node("td_a", context=ros.context)
    destroyed = record_destruction(node)
    me = teardown.participant_identity([node])
    refused = threading.Event()
    real_flock = fcntl.flock

    def flock(f, op):
        try:
            return real_flock(f, op)
        except BlockingIOError:
            refused.set()
            raise
    holder = open(turn_file(ros_domain), "a+")
    fcntl.flock(holder, fcntl.LOCK_EX)            # another process destroying its participant
    monkeypatch.setattr(fcntl, "flock", flock)
    try:
        t, out = start_teardown(node)
        assert refused.wait(10), "the teardown never asked for the turn"
        assert not destroyed, "destroyed its participant while another process held the turn"
    finally:
        released = time.monotonic()
        holder.close()
    t.join(10)
    assert not t.is_alive() and "t1" in out
    assert destroyed[0] >= released
    rec = json.loads(turn_file(ros_domain).read_text())
    assert rec["pid"] == os.getpid() and rec["prefix"] == me["prefix"] and rec["domain"] == ros_domain
    assert 0 <= time.monotonic() - rec["released"] < 10
    assert "warning" not in capfd.readouterr().err


def test_a_participant_waits_until_its_predecessor_has_left_the_graph(ros, ros_domain, capfd, monkeypatch):
    ghost_ctx = rclpy.Context()
    rclpy.init(context=ghost_ctx, domain_id=ros_domain)
    ghost = Node("ghost", context=ghost_ctx)
    node = Node("td_b", context=ros.context)
    destroyed = record_destruction(node)
    gone_prefix = teardown.participant_identity([ghost])["prefix"]
    wait_until(lambda: gone_prefix in (teardown._prefixes_in_graph([node]) or set()), 10,
               what="the ghost participant in the graph")
    saw_ghost = threading.Event()
    look = teardown._prefixes_in_graph

    def spy(nodes):
        seen = look(nodes)
        if seen and gone_prefix in seen:
            saw_ghost.set()
        return seen
    monkeypatch.setattr(teardown, "_prefixes_in_graph", spy)
    # the previous holder of the turn has just released it, but its participant is still in the graph
    turn_file(ros_domain).write_text(json.dumps({"pid": 1, "prefix": gone_prefix, "released": time.monotonic()}))
    t, out = start_teardown(node)
    try:
        assert saw_ghost.wait(10), "the teardown never looked for its predecessor"
        assert not destroyed, "destroyed its participant before its predecessor had left"
    finally:
        gone = time.monotonic()
        ghost.destroy_node()
        ghost_ctx.try_shutdown()
    t.join(10)
    assert not t.is_alive()
    assert destroyed[0] >= gone
    assert out["t1"] - gone < 1.0, out["t1"] - gone        # when the ghost left, not at the wait's bound
    assert "warning" not in capfd.readouterr().err


def test_a_stale_record_costs_no_wait(ros, ros_domain, capfd):
    """A record left by a run long gone (its participant's prefix never reappears) is not waited on."""
    node = Node("td_c", context=ros.context)
    turn_file(ros_domain).write_text(json.dumps({"pid": 1, "prefix": "00" * 12,
                                                 "released": time.monotonic() - 3600}))
    t, out = start_teardown(node)
    t.join(10)
    assert not t.is_alive() and out["t1"] - out["t0"] < teardown.TURN_DEPART_S / 2
    assert "warning" not in capfd.readouterr().err


def test_after_a_shutdown_the_turn_still_runs_on_the_given_domain(ros_domain, capfd):
    """SIGTERM shuts the context down before the teardown: the domain comes from the identity taken
    before, and the missing graph costs a margin, not an error."""
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=ros_domain)
    node = Node("td_d", context=ctx)
    me = teardown.participant_identity([node])
    ctx.try_shutdown()
    turn_file(ros_domain).write_text("not json")
    t, out = start_teardown(node, me)
    t.join(10)
    assert not t.is_alive() and "t1" in out
    assert json.loads(turn_file(ros_domain).read_text())["prefix"] == me["prefix"]
    assert "warning" not in capfd.readouterr().err
