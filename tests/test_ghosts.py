"""Who carries a graph node's name (rehab_runtime.trust.nodes_by_life): a node of a live process counts,
one of a process that has exited (a SIGKILL: no goodbye, so discovery keeps its participant until the
lease ends) is a ghost. The other process is written here with plain rclpy."""
from __future__ import annotations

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
        assert trust.nodes_by_life(observer, "/robot_sim") == (2, 0)
        other.kill()
        other.wait(timeout=30)
        if not both():
            pytest.skip("discovery dropped the killed participant at once: no ghost to tell apart")
        assert trust.nodes_by_life(observer, "/robot_sim") == (1, 1)
    finally:
        other.kill()
        other.communicate(timeout=30)


def test_a_gid_of_fast_dds_tells_host_and_pid_and_another_vendors_nothing():
    gid = bytes.fromhex("010f78fd344b4b070000000000000303")
    assert trust.participant(gid) == (0xfd78, 0x4b34)
    assert trust.participant(bytes.fromhex("0110" + "00" * 14)) is None
