"""Who publishes on the graph's topics, as rehab_runtime.trust reads the graph API (answers the test
writes): a node not among the graph's publishers of a topic is a stranger, a second endpoint of a graph
node is "a second" copy of it, a nameless endpoint counts once it stays nameless past its grace."""
from __future__ import annotations

import types

import pytest

from rehab_runtime import trust

pytestmark = pytest.mark.unit


def _node(infos, ns="/"):
    return types.SimpleNamespace(get_namespace=lambda: ns, resolve_topic_name=lambda t: "/" + t,
                                 get_publishers_info_by_topic=lambda name: infos)


def _info(name, ns="/", gid=b"\x01\x0f" + bytes(14)):
    return types.SimpleNamespace(node_name=name, node_namespace=ns, endpoint_gid=gid)


def test_a_copy_of_a_graph_node_and_a_stranger_are_named_on_its_topic():
    node = _node([_info("aan_controller"), _info("aan_controller"), _info("stranger")])
    assert trust.strangers(node, "torque_command") == ["a second /aan_controller", "/stranger"]
    assert trust.strangers(_node([_info("aan_controller")]), "torque_command") == []


def test_a_nameless_endpoint_counts_only_once_it_stays_nameless():
    node, unnamed = _node([_info(trust.UNKNOWN_NODE, gid=b"\xab" * 16)]), {}
    assert trust.strangers(node, "torque_command", unnamed, now=10.0, grace_s=2.0) == []
    assert trust.strangers(node, "torque_command", unnamed, now=11.9, grace_s=2.0) == []
    said = trust.strangers(node, "torque_command", unnamed, now=12.1, grace_s=2.0)
    assert said == ["an endpoint not (yet) named by any ROS node, GID " + "ab" * 12]
