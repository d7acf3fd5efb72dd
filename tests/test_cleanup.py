"""What dead processes leave in /dev/shm is removed (rehab_bringup.cleanup, ./rehab clean, and every session at
its start): Fast DDS port files and their semaphores that no live process holds and that are older than the
grace, never one a live process holds or one just made; shown after a SIGKILL of a real participant."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rehab_bringup import cleanup
from rehab_runtime import domains

SHM = Path("/dev/shm")


def _port(name: str, age_s: float) -> list[Path]:
    files = [SHM / name, SHM / f"sem.{name}_mutex"]
    for f in files:
        f.write_bytes(b"\0" * 64)
        t = time.time() - age_s
        os.utime(f, (t, t))
    return files


@pytest.mark.unit
def test_only_unheld_old_ports_are_stale():
    tag = f"{os.getpid()}{time.monotonic_ns() % 10**6}"
    stale = _port(f"fastrtps_port9{tag}1", 3600)
    young = _port(f"fastrtps_port9{tag}2", 0)
    held = _port(f"fastrtps_port9{tag}3", 3600)
    keep_open = open(held[0], "rb")             # a live process holds it
    try:
        found = set(cleanup.stale_ports())
        assert set(stale) <= found and not (set(young) | set(held)) & found, found
        cleanup.clean_ports()
        assert not any(f.exists() for f in stale) and all(f.exists() for f in young + held)
    finally:
        keep_open.close()
        for f in stale + young + held:
            f.unlink(missing_ok=True)


@pytest.mark.system
@pytest.mark.alone          # cleans every unheld port at once: another test's just-made ports too
def test_a_sigkilled_participants_ports_are_removed_and_a_live_ones_kept(ros_domain):
    code = ("import rclpy, sys, time; rclpy.init(); n = rclpy.create_node('shm_probe'); "
            "n.create_publisher(__import__('std_msgs.msg', fromlist=['String']).String, 'probe', 10); "
            "print('up', flush=True); time.sleep(600)")
    before = set(os.listdir(SHM))
    # the live one on a domain of its own: a peer that discovered the dead one would map its ports to send
    # to it, and hold them until it noticed the peer gone
    other = domains.allocate_domain()
    live = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True,
                            env=dict(os.environ, ROS_DOMAIN_ID=str(other)))
    dead = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        assert live.stdout.readline().strip() == "up" and dead.stdout.readline().strip() == "up"
        theirs = {n for n in set(os.listdir(SHM)) - before if cleanup._PORT.match(n)}
        os.kill(dead.pid, signal.SIGKILL)
        dead.wait()
        groups: dict = {}
        for n in theirs:
            groups.setdefault(cleanup._PORT.match(n).group(1), set()).add(n)
        used = cleanup.shm_in_use()
        held = {k for k, g in groups.items() if g & used}
        left = set().union(*(g for k, g in groups.items() if k not in held)) if len(held) < len(groups) else set()
        assert theirs and left and held, groups                 # the dead one's own ports, and the live one's
        cleanup.clean_ports(grace_s=0.0)
        now = set(os.listdir(SHM))
        assert not left & now, left & now                       # the dead one's gone, with their semaphores
        assert all(groups[k] <= now for k in held)               # a port the live one holds kept whole
    finally:
        for p in (live, dead):
            if p.poll() is None:
                p.kill()
                p.wait()
        domains.release_domain(other)
