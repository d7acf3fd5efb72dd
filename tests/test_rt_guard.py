"""The real-time guard (rehab_bringup.rt_guard): a graph at SCHED_FIFO that takes every core is
demoted and named, and one that leaves the machine a share is left alone. The processes here are
written in the test; the scheduler's own answer (``os.sched_getscheduler``) is the truth."""
from __future__ import annotations

import hashlib
import os
import resource
import subprocess
import sys
import threading
import time

import pytest

from rehab_bringup.errors import Starved
from rehab_bringup.processes import Processes, fifo_priority_error
from rehab_bringup import rt_guard
from rehab_bringup.rt_guard import RealtimeGuard

from helpers import wait_until

pytestmark = [pytest.mark.system, pytest.mark.alone]      # conftest: never beside another test

PRIORITY = 40


def _fifo_with_a_kernel_backstop():
    # if the guard failed, the kernel ends the spinner after 10 s of real-time CPU (SIGXCPU), and the
    # test fails on the missing verdict instead of taking the machine
    resource.setrlimit(resource.RLIMIT_RTTIME, (10_000_000, 12_000_000))
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))


def _start(code: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-c", code], preexec_fn=_fifo_with_a_kernel_backstop)


def _policies(pid: int) -> set:
    return {os.sched_getscheduler(int(tid)) for tid in os.listdir(f"/proc/{pid}/task")}


def _realtime_elsewhere() -> list[str]:
    """User processes (not kernel threads) with a thread at SCHED_FIFO or SCHED_RR: another test's
    leftover, which would take a core from the spinners and change the guard's figures."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            cmd = open(f"/proc/{pid}/cmdline", "rb").read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        if not cmd:
            continue            # a kernel thread (migration/N and the like run at SCHED_FIFO)
        try:
            if _policies(int(pid)) & {os.SCHED_FIFO, os.SCHED_RR}:
                found.append(f"pid {pid} ({cmd[:120]})")
        except OSError:         # it (or a thread of it) ended while read
            pass
    return found


@pytest.fixture
def realtime():
    why = fifo_priority_error(PRIORITY)
    if why:
        pytest.skip(f"needs real-time priority: {why}")
    # the rules' figures are of the spinners alone on every core: a real-time process left by an earlier
    # test is that test's defect, named here rather than read as the guard's
    try:                                        # an earlier test's processes may still be exiting
        wait_until(lambda: not _realtime_elsewhere(), 10.0, what="other real-time processes to end")
    except pytest.fail.Exception:
        pytest.fail(f"real-time processes still running 10 s on: {_realtime_elsewhere()}")


def _demoted_and_named(guard, spinners, words: str) -> str:
    try:
        wait_until(lambda: guard.fault() is not None, 30.0, what="the guard's verdict")
    except pytest.fail.Exception:   # its figures say which rule was not met
        pytest.fail(f"no verdict from the guard within 30 s; its figures: {guard.close()}")
    verdict = guard.fault()
    assert words in verdict and "demoted to SCHED_OTHER" in verdict, verdict
    for p in spinners:
        assert p.poll() is None                      # demoted, not killed: its stack can still be read
        assert _policies(p.pid) == {os.SCHED_OTHER}, p.pid
    # the runner has a CPU again: this loop's 10 ms polls are not starved
    gaps, last = [], time.monotonic()
    for _ in range(20):
        time.sleep(0.01)
        gaps.append(time.monotonic() - last)
        last = time.monotonic()
    assert max(gaps) < 0.5, gaps
    return verdict


@pytest.mark.parametrize("rule, words", [
    ({"deadline_s": 3.0}, "did not end the real-time graph within its deadline of 3 s"),
    # a kernel that throttles real time (kernel.sched_rt_runtime_us) leaves the runner a share (it
    # waited a third of the time here): a short window and a low waiting share show the rule
    ({"window_s": 2.0, "wait_limit": 0.05}, "took every core"),
])
def test_a_graph_that_takes_every_core_is_demoted_and_named(realtime, tmp_path, rule, words):
    """A busy loop at SCHED_FIFO on every core: the runner gets (nearly) no CPU and could enforce no
    timeout; the guard above it demotes the loops and says why."""
    spinners = [_start("while True: pass") for _ in os.sched_getaffinity(0)]
    try:
        with RealtimeGuard(tmp_path, **rule) as guard:
            for p in spinners:
                guard.watch(p.pid)
            print(_demoted_and_named(guard, spinners, words))
            procs = Processes(tmp_path, {})        # a session's processes under this guard: it fails, Starved
            procs.guard = guard
            with pytest.raises(Starved, match=words):
                procs.raise_if_starved()
    finally:
        for p in spinners:
            p.kill()
            p.wait()


def test_a_runner_whose_main_thread_waits_behind_a_starved_thread_is_seen(realtime, tmp_path):
    """The runner's main thread blocked (not on a run queue: it waits on a lock, as it does on the GIL)
    behind one of its own threads that the spinners starve: that thread's waiting trips the guard."""
    spinners = [_start("while True: pass") for _ in os.sched_getaffinity(0)]
    done, seen = threading.Event(), []

    def poll():                         # runnable all along: the thread the main one waits behind
        deadline = time.monotonic() + 30.0
        while guard.fault() is None and time.monotonic() < deadline:
            pass
        seen.append(guard.fault())
        done.set()
    try:
        with RealtimeGuard(tmp_path, window_s=2.0, wait_limit=0.05) as guard:
            for p in spinners:
                guard.watch(p.pid)
            threading.Thread(target=poll, daemon=True).start()
            assert done.wait(60.0), "the polling thread never ended"
            assert seen[0] is not None, f"no verdict from the guard within 30 s; its figures: {guard.close()}"
            print(_demoted_and_named(guard, spinners, "took every core"))
    finally:
        for p in spinners:
            p.kill()
            p.wait()


def test_a_graph_that_blocks_every_period_is_left_alone(realtime, tmp_path):
    # a 1 kHz loop that sleeps between its steps, as a control loop does
    loop = _start("import time\nend = time.monotonic() + 3\nwhile time.monotonic() < end: time.sleep(0.001)")
    with RealtimeGuard(tmp_path, window_s=2.0, wait_limit=0.05) as guard:      # the rules as the spinners met them
        guard.watch(loop.pid)
        assert _policies(loop.pid) == {os.SCHED_FIFO}
        assert loop.wait(timeout=20) == 0
        figures = guard.close()
    assert figures["verdict"] is None, figures
    assert 0.0 < figures["worst"]["graph_share"] < 0.3, figures        # a whole window was judged


#: a control loop that takes most of its core: busy 8.5 ms, asleep 1.5 ms, for 6 s
HEAVY = ("import time\nend = time.monotonic() + 6\nwhile time.monotonic() < end:\n"
         "    t = time.monotonic() + 0.0085\n    while time.monotonic() < t: pass\n    time.sleep(0.0015)")


def test_a_graph_that_loads_every_core_but_leaves_the_runner_a_share_is_left_alone(realtime, tmp_path):
    """The graph at SCHED_FIFO takes most of every core (85 % duty), and the runner has more threads that
    want a CPU than it gets (they wait, together, several times the window): the runner still runs (a
    share of a core), so it can enforce its own timeout; the guard leaves the graph alone. The CI run
    whose session the guard failed over such figures (88 % of 2 cores, the runner's threads waiting 808 %)."""
    stop = threading.Event()
    data = bytes(1 << 20)

    def work():                         # hashing a large buffer releases the GIL: every thread wants a CPU
        while not stop.is_set():
            hashlib.sha256(data).digest()
    workers = [threading.Thread(target=work, daemon=True) for _ in range(8)]   # the most of what other work leaves
    loops = [_start(HEAVY) for _ in os.sched_getaffinity(0)]
    try:
        with RealtimeGuard(tmp_path, window_s=2.0) as guard:
            for p in loops:
                guard.watch(p.pid)
            for w in workers:
                w.start()
            for p in loops:
                assert p.wait(timeout=30) == 0
            figures = guard.close()
    finally:
        stop.set()
        for p in loops:
            p.kill()
            p.wait()
    assert figures["verdict"] is None, figures
    worst = figures["worst"]
    # the figures the old rule (the graph's share and the runner's waiting alone) would have tripped on
    assert worst["graph_share"] >= 0.75 and worst["runner_wait_share"] >= 0.95, worst
    assert worst["runner_run_share"] >= rt_guard.RUNNER_RUN_SHARE * len(os.sched_getaffinity(0)), worst
