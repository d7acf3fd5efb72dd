"""The graph split over two hosts (``./rehab session --hosts``): the robot side in one network
namespace, the control side and the recorder in another, joined by a veth link. Skipped, with the
reason, where network namespaces cannot be made (not root, no iproute2)."""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
from mcap.reader import make_reader

from aan_core import scenario
from rehab_bringup import hosts

from helpers import assert_equal_to_offline

pytestmark = pytest.mark.system

ROBOT_SIDE = ("joint_states", "interaction_torque", "handle_wrench", "clock", "patient/joint_torque",
              "patient/handle_wrench")


@pytest.fixture(scope="module")
def netns():
    why = hosts.unavailable()
    if why:
        pytest.skip(f"two hosts cannot be made here: {why}")


def _ours(pid: int) -> list[str]:
    """What a session of process ``pid`` could leave: its namespaces, a link in the machine's own
    namespace, a discovery server still running."""
    out = subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout
    left = [ln.split()[0] for ln in out.splitlines() if ln.startswith(f"rehab-{pid}-")]
    links = subprocess.run(["ip", "-o", "link"], capture_output=True, text=True).stdout
    left += [f"link {x}" for x in (f"rh{pid}r", f"rh{pid}c") if f" {x}@" in links or f" {x}:" in links]
    servers = subprocess.run(["pgrep", "-f", "fast-discovery-server"], capture_output=True, text=True).stdout.split()
    left += [f"discovery server {s}" for s in servers if _parent(int(s)) == pid]
    return left


def _parent(pid: int) -> int | None:
    try:
        return int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
    except (OSError, IndexError, ValueError):
        return None


@pytest.mark.parametrize("discovery", hosts.DISCOVERY)
def test_lockstep_across_the_link_equals_offline_and_the_bag_is_complete(netns, tmp_path, discovery):
    """Each way to discover (multicast; static unicast peers and a discovery server, on a link without
    multicast, so only their own way can discover): the session equals offline to 1e-9, the bag
    (written on the control side) holds every message the nodes sent, the robot side's messages
    crossed the link (its byte count, read by the test from the kernel, is at least what they need),
    and nothing of the session is left (namespaces, a link, a discovery server)."""
    out, bag = tmp_path / "hosts.json", tmp_path / "hosts.mcap"
    p = subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--hosts", "--discovery", discovery,
                          "--set", "trials=1", "--bag", str(bag), "--json", str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode == 0 and "Traceback" not in stderr, stdout[-3000:] + stderr[-3000:]
    assert _ours(p.pid) == []                       # both namespaces, and the link with them, are gone
    res = json.loads(out.read_text())
    assert_equal_to_offline(res, scenario.load("paper-3.1a", {"trials": 1}))
    assert res["layout"] == "sides" and res["hosts"]["discovery"] == discovery
    assert res["bag_check"]["ok"] and res["bag_check"]["differences"] == {}
    with open(bag, "rb") as f:
        stats = make_reader(f).get_summary()
    counts = {stats.channels[c].topic: n for c, n in stats.statistics.channel_message_counts.items()}
    robot_side = sum(counts.get("/" + t, 0) for t in ROBOT_SIDE)
    assert robot_side >= 6 * 10_000, counts
    # a message is at least its RTPS header and data submessage (> 40 B) each time it crosses
    assert res["hosts"]["link"]["tx_bytes"] > 40 * robot_side, (res["hosts"]["link"], robot_side)
    assert f"on two hosts ({discovery} discovery)" in stdout and "two hosts (" in stdout


@pytest.mark.alone
def test_real_time_across_the_link_reports_its_latency(netns, tmp_path):
    """Real time at 500 Hz over the link: the plant's figures (missed deadlines, state → command
    latency, which is the link's round trip plus the controller) are reported, whatever the verdict
    on this shared machine (its JSON is written either way)."""
    out = tmp_path / "rt.json"
    p = subprocess.Popen([sys.executable, "-m", "rehab_bringup.session", "paper-3.1a", "--hosts", "--mode", "realtime",
                          "--no-bag", "--json", str(out), "--set", "dt=0.002", "--set", "trials=1",
                          "--set", "trial_period=2.0", "--set", "metrics.sample_period=0.02",
                          "--set", "initial.q=[1.3,0.2]", "--set", "initial.dq=[0.0,0.0]"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    stdout, stderr = p.communicate(timeout=600)
    assert p.returncode in (0, 1) and "Traceback" not in stderr, stdout[-2000:] + stderr[-2000:]
    res = json.loads(out.read_text())
    # on a busy machine the verdict may fail, but then it says so, naming each cause, and exits 1: the exit
    # and the JSON's verdict agree, and every reason the JSON holds is in the one error line
    assert (p.returncode == 0) == res["verdict"]["ok"], (p.returncode, res["verdict"])
    if p.returncode == 1:
        error = next(x for x in stderr.splitlines() if x.startswith("error: real-time verdict: "))
        assert all(r in error for r in res["verdict"]["reasons"]), (error, res["verdict"]["reasons"])
    plant = res["nodes"]["/robot_sim"]
    assert plant["trial_steps"] > 0.9 * 2.0 / 0.002
    assert 0 < plant["latency_ms_p50"] <= plant["latency_ms_p99"]
    assert res["hosts"]["link"]["rx_packets"] > plant["trial_steps"] / 2     # the commands came over the link
    assert _ours(p.pid) == []


def test_the_namespaces_of_a_session_that_is_gone_are_removed(netns):
    """A session killed with SIGKILL cannot remove its namespaces; the next one removes those of a
    dead pid (and leaves those of a live process alone)."""
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    names = [f"rehab-{dead.pid}-robot", f"rehab-{os.getpid()}-robot"]
    for n in names:
        subprocess.run(["ip", "netns", "add", n], check=True)
    try:
        assert f"rehab-{dead.pid}-robot" in hosts.clean_stale()
        left = hosts.namespaces()
        assert names[0] not in left and names[1] in left
    finally:
        for n in names:
            subprocess.run(["ip", "netns", "del", n], capture_output=True)


PROBE = """
import sys, time, rclpy
from rclpy.executors import SingleThreadedExecutor
from std_msgs.msg import String
role, seconds = sys.argv[1], float(sys.argv[2])
ctx = rclpy.Context(); rclpy.init(context=ctx)
node = rclpy.create_node("probe_" + role, context=ctx)
ex = SingleThreadedExecutor(context=ctx); ex.add_node(node)
got = []
if role == "talker":
    pub = node.create_publisher(String, "probe", 10)
else:
    node.create_subscription(String, "probe", got.append, 10)
end = time.monotonic() + seconds
while time.monotonic() < end:
    if role == "talker":
        pub.publish(String(data="x"))
    ex.spin_once(timeout_sec=0.01)
print(len(got))
"""


def _heard(net, env_of) -> int:
    """Messages a listener on the control side heard from a talker on the robot side (each a plain
    rclpy process written here) in 6 s, with the environment ``env_of(side)``."""
    talker = subprocess.Popen([*net.prefix("robot"), sys.executable, "-c", PROBE, "talker", "6"], env=env_of("robot"),
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    listener = subprocess.run([*net.prefix("control"), sys.executable, "-c", PROBE, "listener", "6"],
                              env=env_of("control"), capture_output=True, text=True, timeout=60)
    talker.wait(timeout=60)
    return int(listener.stdout.strip() or 0)


@pytest.mark.parametrize("discovery", ["peers", "server"])
def test_without_multicast_it_is_the_unicast_way_that_joins_the_hosts(netns, ros_domain, tmp_path, discovery):
    """The link carries multicast, so a test of ``peers`` or ``server`` passing could be multicast's
    doing. Two processes written here, across the session's namespaces with its environment for each
    side, hear each other; without the static peers (LOCALHOST alone), or once the discovery server
    is gone, they do not."""
    net = hosts.TwoHosts(discovery)
    net.up(tmp_path)
    try:
        base = dict(os.environ, ROS_DOMAIN_ID=str(ros_domain))
        assert _heard(net, lambda side: net.env(side, base)) > 100
        if discovery == "peers":
            without = lambda side: {k: v for k, v in net.env(side, base).items() if k != "ROS_STATIC_PEERS"}  # noqa: E731
        else:
            net._server.terminate()
            net._server.wait(timeout=10)
            without = lambda side: net.env(side, base)  # noqa: E731
        assert _heard(net, without) == 0
    finally:
        net.down()
    assert _ours(os.getpid()) == []
