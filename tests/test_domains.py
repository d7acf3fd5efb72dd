"""The machine's domain lock (rehab_runtime.domains): a domain held by a session, a test or a child
it started is never handed out again while the holder lives. No DDS: the lock is a file lock."""
from __future__ import annotations

import subprocess
import sys

import pytest

from rehab_runtime import domains

pytestmark = pytest.mark.unit


def test_a_child_holding_the_domain_lock_keeps_the_domain_taken():
    """Sessions and benchmarks pass their domain lock to the processes they start: after the parent
    lets go (or dies), the domain stays taken until the last of them exits."""
    d = domains.allocate_domain()
    child = subprocess.Popen([sys.executable, "-c", "input()"], stdin=subprocess.PIPE, text=True,
                             pass_fds=(domains.domain_lock_fd(d),))
    try:
        domains.release_domain(d)
        with pytest.raises(domains.DomainError, match="held by another"):
            domains.allocate_domain(d)
    finally:
        child.communicate("\n", timeout=10)
    assert domains.allocate_domain(d) == d
    domains.release_domain(d)


def test_an_explicit_domain_held_by_another_session_is_refused():
    holder = subprocess.Popen([sys.executable, "-c", "from rehab_runtime import domains; "
                               "print(domains.allocate_domain(), flush=True); input()"],
                              stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        d = int(holder.stdout.readline())
        with pytest.raises(domains.DomainError, match=f"ROS_DOMAIN_ID {d} is held"):
            domains.allocate_domain(d)
    finally:
        holder.stdin.close()
        holder.wait(timeout=30)
    assert domains.allocate_domain(d) == d          # free again once its holder is gone
    domains.release_domain(d)


def test_allocation_never_hands_out_a_domain_this_process_holds(ros_domain, monkeypatch):
    """Even when the held domain (the fixture's) is the first one tried, allocation passes it by; asked
    for explicitly, it is re-entrant for its holder."""
    class HeldFirst:
        def __init__(self, seed):
            pass

        def shuffle(self, ids):
            ids.sort(key=lambda i: i != ros_domain)
    monkeypatch.setattr(domains.random, "Random", HeldFirst)
    monkeypatch.setattr(domains, "last_used", lambda i: 0)     # least recently used first: all alike
    d = domains.allocate_domain()
    try:
        assert d != ros_domain and d in domains.DOMAINS
    finally:
        domains.release_domain(d)
    assert domains.allocate_domain(ros_domain) == ros_domain


def test_a_domain_just_let_go_is_handed_out_after_every_other(monkeypatch, tmp_path):
    """Least recently used first: a domain its holder has just released (its participants may still be
    going down, a killed one's linger until their lease ends) comes back only once every other free
    domain has been handed out. In a lock directory of its own, every domain taken in turn."""
    monkeypatch.setattr(domains, "lock_dir", lambda: tmp_path)
    monkeypatch.setattr(domains, "_held_locks", {})
    first = domains.allocate_domain()
    domains.release_domain(first)
    taken = [domains.allocate_domain() for _ in range(len(domains.DOMAINS) - 1)]
    try:
        assert sorted(taken) == sorted(set(domains.DOMAINS) - {first})
        assert domains.allocate_domain() == first
        with pytest.raises(domains.DomainError, match="no free ROS_DOMAIN_ID"):
            domains.allocate_domain()
    finally:
        for d in list(domains._held_locks):
            domains.release_domain(d)


@pytest.mark.parametrize("bad", [-1, 233, 999])
def test_a_domain_ros_does_not_accept_is_refused_naming_the_range(bad):
    with pytest.raises(domains.DomainError, match=rf"ROS_DOMAIN_ID {bad} is outside 0..232"):
        domains.allocate_domain(bad)
    assert not domains.holds(bad)


def test_a_shell_takes_a_domain_for_the_processes_it_starts():
    """``eval "$(./rehab domain N)"``: the shell holds N's lock (on a descriptor its children
    inherit) and exports it; no session or test takes N while the shell lives; N is free once it exits."""
    d = domains.allocate_domain()
    domains.release_domain(d)
    p = subprocess.Popen(["bash", "-c", f'eval "$("{sys.executable}" -m rehab_runtime.domains {d})" && '
                                        f'echo "held $ROS_DOMAIN_ID $ROS_AUTOMATIC_DISCOVERY_RANGE" && read line'],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert p.stdout.readline().strip() == f"held {d} LOCALHOST"
        with pytest.raises(domains.DomainError, match=f"ROS_DOMAIN_ID {d} is held"):
            domains.allocate_domain(d)
    finally:
        p.stdin.close()
        p.wait(timeout=30)
    assert domains.allocate_domain(d) == d
    domains.release_domain(d)


def test_a_shell_asking_for_a_domain_ros_refuses_gets_one_error_line():
    p = subprocess.run(["bash", "-c", f'eval "$("{sys.executable}" -m rehab_runtime.domains 500)" && echo taken'],
                       capture_output=True, text=True, timeout=30)
    assert p.returncode != 0 and "taken" not in p.stdout
    assert p.stderr.strip().splitlines() == ["error: ROS_DOMAIN_ID 500 is outside 0..232, the domains ROS 2 accepts "
                                             "(1..101 also keep clear of Linux's ephemeral ports)"], p.stderr
