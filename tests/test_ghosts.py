"""Who carries a graph node's name (rehab_runtime.trust.nodes_by_life): a node of a live process counts,
one of a process that has exited (a SIGKILL: no goodbye, so discovery keeps its participant until the
lease ends) is a ghost. The other process is written here with plain rclpy."""
from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from rehab_runtime import trust

from helpers import wait_until

pytestmark = pytest.mark.system       # a second process

OTHER = textwrap.dedent('''
    import rclpy
    rclpy.init()
    node = rclpy.create_node("robot_sim")
    print("ready", flush=True)
    while rclpy.ok():
        rclpy.spin_once(node, timeout_sec=0.1)
''')


def test_a_node_of_a_killed_process_is_a_ghost_and_one_of_a_live_process_is_not(ros, tmp_path):
    observer = ros.node("observer")
    ros.node("robot_sim")                       # this process's own, as the graph's would be
    script = tmp_path / "other.py"
    script.write_text(OTHER)
    other = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert other.stdout.readline().strip() == "ready"
        both = lambda: sum(n == "robot_sim" for n, _ in observer.get_node_names_and_namespaces()) == 2  # noqa: E731
        rosouts = lambda: sum(i.node_name == "robot_sim"                                                # noqa: E731
                              for i in observer.get_publishers_info_by_topic("/rosout")) == 2
        wait_until(lambda: both() and rosouts(), 20.0, ros.spin, "the other process's robot_sim")
        assert trust.nodes_by_life(observer, "/robot_sim") == {"ours": 0, "others": 2, "ghosts": 0, "unknown": 0}
        mine = trust.nodes_by_life(observer, "/robot_sim", own={os.getpid()})
        assert mine == {"ours": 1, "others": 1, "ghosts": 0, "unknown": 0}, mine
        said = trust.others_named(observer, "/robot_sim", own={os.getpid()})     # whose process, by its command
        assert said.startswith(f"pid {other.pid & 0xFFFF} on host id") and f"{sys.executable} {script}" in said, said
        other.kill()
        other.wait(timeout=30)
        if not both():
            pytest.skip("discovery dropped the killed participant at once: no ghost to tell apart")
        assert trust.nodes_by_life(observer, "/robot_sim", own={os.getpid()}) == \
            {"ours": 1, "others": 0, "ghosts": 1, "unknown": 0}
    finally:
        other.kill()
        other.communicate(timeout=30)


def test_a_gid_of_fast_dds_tells_host_and_pid_and_another_vendors_nothing():
    gid = bytes.fromhex("010f78fd344b4b070000000000000303")
    assert trust.participant(gid) == (0xfd78, 0x4b34)
    assert trust.participant(bytes.fromhex("0110" + "00" * 14)) is None


def test_the_supervisor_counts_a_second_node_once_it_stays_or_is_there_at_the_end(ros, monkeypatch):
    """Driven on a clock of the test's, the graph API's answers the test's: a second live /robot_sim
    counts once it has stayed IMPOSTOR_S (a session just ended on the domain is still going down), or at
    the end (``confirm_impostors``) once there SEEN_BEFORE_S; one that leaves before is not counted. A ghost is named, not
    counted, until it has lingered GHOST_S; one that went away and comes back starts its clock again."""
    from rehab_bringup import names as N
    from rehab_bringup import supervisor as S
    clock = [100.0]
    monkeypatch.setattr(N.time, "monotonic", lambda: clock[0])
    life = {"/robot_sim": (2, 0)}            # (live, ghosts), as GraphNames._lives tells them
    monkeypatch.setattr(N.GraphNames, "_lives", lambda self, fq: (*life[fq], 0))
    sup = ros.add(S.SessionSupervisor(trials=1, with_recorder=False, context=ros.context))
    sup.get_node_names_and_namespaces = lambda: [("robot_sim", "/"), ("robot_sim", "/"), ("session_supervisor", "/")]

    def at(t):
        clock[0] = 100.0 + t
        sup.names.look_for_impostors()
        return dict(sup.names.impostors), dict(sup.names.ghosts)

    assert at(0.0) == ({}, {}) and at(N.IMPOSTOR_S - 0.1) == ({}, {})
    life["/robot_sim"] = (1, 0)                     # it left before it counted
    assert at(N.IMPOSTOR_S + 0.1) == ({}, {})
    life["/robot_sim"] = (2, 0)                     # back: its clock starts again
    assert at(N.IMPOSTOR_S + 0.2) == ({}, {}) and at(2 * N.IMPOSTOR_S + 0.3) == ({"/robot_sim": 1}, {})
    fresh = ros.add(S.SessionSupervisor(trials=1, with_recorder=False, context=ros.context))
    fresh.get_node_names_and_namespaces = sup.get_node_names_and_namespaces
    assert fresh.names.confirm_impostors() == {}                         # first seen at the very end: a moment's
    clock[0] += N.SEEN_BEFORE_S
    assert fresh.names.confirm_impostors() == {"/robot_sim": 1}          # there a second before the end: counts

    life["/robot_sim"] = (1, 1)                     # a ghost: named, not counted
    ghostly = ros.add(S.SessionSupervisor(trials=1, with_recorder=False, context=ros.context))
    ghostly.get_node_names_and_namespaces = sup.get_node_names_and_namespaces
    sup = ghostly
    assert at(0.0) == ({}, {"/robot_sim": 1})
    life["/robot_sim"] = (1, 0)                     # gone, its lease over
    at(N.GHOST_S)
    life["/robot_sim"] = (1, 1)                     # a new ghost later: not past GHOST_S at once
    assert at(N.GHOST_S + 1.0)[0] == {} and at(2 * N.GHOST_S)[0] == {}
    assert at(2 * N.GHOST_S + 2.0)[0] == {}         # 31 s lingering: live now, but counted after IMPOSTOR_S
    assert at(2 * N.GHOST_S + 2.0 + N.IMPOSTOR_S + 0.1)[0] == {"/robot_sim": 1}


def test_the_graphs_own_node_listed_twice_is_no_impostor_and_a_node_no_endpoint_tells_apart_is_named(ros, monkeypatch):
    """With the session's pids known: its own node, listed twice for a moment (a process going down), is
    one node; another process's is live; a node without /rosout is named (``unconfirmed``), not counted."""
    from rehab_bringup import names as N
    from rehab_bringup import supervisor as S
    clock = [0.0]
    monkeypatch.setattr(N.time, "monotonic", lambda: clock[0])
    kinds = {"ours": 2, "others": 0, "ghosts": 0, "unknown": 0}
    monkeypatch.setattr(N.trust, "nodes_by_life", lambda node, fq, own: dict(kinds))
    sup = ros.add(S.SessionSupervisor(trials=1, with_recorder=False, context=ros.context, own_pids=lambda: {1234}))
    sup.get_node_names_and_namespaces = lambda: [("robot_sim", "/"), ("robot_sim", "/")]
    for t in (0.0, 10.0):
        clock[0] = t
        sup.names.look_for_impostors()
    assert sup.names.impostors == {} and sup.names.confirm_impostors() == {}
    kinds.update(ours=1, unknown=1)
    clock[0] = 20.0
    sup.names.look_for_impostors()
    clock[0] = 30.0
    sup.names.look_for_impostors()
    assert sup.names.impostors == {} and sup.names.unconfirmed == {"/robot_sim": 1}
    kinds.update(unknown=0, others=1)
    for t in (40.0, 50.0):
        clock[0] = t
        sup.names.look_for_impostors()
    assert sup.names.impostors == {"/robot_sim": 1}
