"""Fixtures shared by the tests in this directory (test_recorder, test_graph, test_session).

- ``ros_domain``: a machine-unique ROS_DOMAIN_ID (rehab_runtime.domains.allocate_domain, released after
  the test), ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST and a private ROS_LOG_DIR, set in os.environ
  before any Context is made (subprocesses inherit them); yields the id.
- ``ros``: a :class:`RosEnv` in that domain: its own rclpy Context (init / try_shutdown) and the
  project's executor (rehab_runtime.runner.make_executor); nodes made by ``ros.node()`` or given to
  ``ros.add()`` are destroyed at the end.
"""
from __future__ import annotations

import os

import pytest
import rclpy
from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
from rclpy.node import Node

from rehab_runtime import domains, runner
from rehab_runtime.teardown import teardown

# the graph's Fast DDS profile (its partition) for every participant of the tests, as ./rehab test
# sets it: before any participant, since Fast DDS reads it once per process
try:
    os.environ.setdefault("FASTRTPS_DEFAULT_PROFILES_FILE",
                          f"{get_package_share_directory('rehab_bringup')}/config/fastdds.xml")
except PackageNotFoundError:
    pass


class RosEnv:
    """One rclpy Context in the test's private domain and the project's executor."""

    def __init__(self, domain: int):
        self.domain = domain
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.executor = runner.make_executor(self.context)
        self.nodes = []

    def node(self, name: str, **kw) -> Node:
        return self.add(Node(name, context=self.context, **kw))

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def spin(self, timeout: float = 0.01) -> None:
        self.executor.spin_once(timeout_sec=timeout)

    def close(self) -> None:
        teardown(self.executor, list(reversed(self.nodes)), {"domain": self.domain})
        self.context.try_shutdown()


@pytest.fixture
def ros_domain(monkeypatch, tmp_path):
    d = domains.allocate_domain()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(d))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.setenv("ROS_LOG_DIR", str(tmp_path / "ros_log"))
    try:
        yield d
    finally:
        domains.release_domain(d)


@pytest.fixture
def ros(ros_domain):
    env = RosEnv(ros_domain)
    try:
        yield env
    finally:
        env.close()
