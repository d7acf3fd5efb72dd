"""A guard above a real-time graph. Processes at SCHED_FIFO outrank everything else on the machine:
a graph that takes every core (a spinning thread, a livelock among its participants) starves the
runner that would enforce its timeout, and a session then hangs instead of failing. The guard is a
small process at a higher SCHED_FIFO priority than any graph (the maximum less one), which sleeps
between readings of the scheduler's own accounting (``/proc/<pid>/task/<tid>/schedstat``: ns on a
CPU and ns waiting for one). It demotes every thread of the graph to SCHED_OTHER, and writes its
verdict with the figures to a report file, when

- the runner's deadline has passed and the runner has not closed the guard (it could not act), or
- over a whole window the graph's threads ran on nearly every core while the runner's threads,
  together, waited for a CPU nearly all the time and got next to none (every thread: the main one may
  be blocked on the GIL that a starved thread holds, and so not waiting for a CPU itself; the GIL may
  pass between starved threads). A graph that merely loads the machine is left alone (README,
  real-time priority), and so is one beside which the runner still runs: its threads may want more
  CPU than they get and wait, together, several times the window, but a runner that gets a share of a
  core enforces its own timeout.

The runner, which then gets a CPU again, fails the session naming it (:meth:`RealtimeGuard.fault`).

Run as ``python -m rehab_bringup.rt_guard --runner PID --report FILE``; graph pids arrive one per
line on stdin; it exits when stdin closes or the runner is gone, writing its largest figures.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import select
import subprocess
import sys
import time
from pathlib import Path

#: seconds between two readings of the scheduler's accounting
PERIOD_S = 0.25
#: the window the figures are taken over, s
WINDOW_S = 10.0
#: the graph's share of every core over the window at or above which it is taking the machine
GRAPH_SHARE = 0.75
#: the runner's threads' waiting for a CPU (summed), as a share of the window, at or above which it is starved
RUNNER_WAIT_SHARE = 0.95
#: ... when, together, they ran less than this share of each core over the window: next to no CPU (Linux
#: 6.12 on gives SCHED_OTHER threads up to 5 % of every CPU beside real-time ones, its fair server)
RUNNER_RUN_SHARE = 0.075


def _schedstat(path: str) -> tuple[int, int] | None:
    """(ns on a CPU, ns waiting on a run queue) of one thread, or None if it is gone."""
    try:
        with open(path) as f:
            run, wait, _ = f.read().split()
        return int(run), int(wait)
    except (OSError, ValueError):
        return None


def _threads(pid: int) -> list[str]:
    try:
        return [f"/proc/{pid}/task/{tid}" for tid in os.listdir(f"/proc/{pid}/task")]
    except OSError:
        return []


def demote(pid: int) -> int:
    """Every thread of ``pid`` to SCHED_OTHER (a thread's policy is its own); returns how many."""
    n = 0
    for task in _threads(pid):
        try:
            os.sched_setscheduler(int(task.rsplit("/", 1)[1]), os.SCHED_OTHER, os.sched_param(0))
            n += 1
        except OSError:
            pass
    return n


class Accounting:
    """The graph's CPU time (all its threads, each counted from its first reading on) and, per thread of
    the runner, its time on a CPU and its waiting for one, in ns, as running totals."""

    def __init__(self, runner: int):
        self.runner = runner
        self.last: dict = {}
        self.graph_ns = 0
        self.waits: dict = {}       # runner thread → ns it has waited on a run queue
        self.runs: dict = {}        # runner thread → ns it has run on a CPU

    def read(self, pids) -> None:
        waits, runs = {}, {}        # the runner's threads now (one that has exited is dropped)
        for task in _threads(self.runner):
            s = _schedstat(task + "/schedstat")
            if s is not None:
                runs[task], waits[task] = s
        self.waits, self.runs = waits, runs
        for pid in pids:
            for task in _threads(pid):
                s = _schedstat(task + "/schedstat")
                if s is None:
                    continue
                if task in self.last:
                    self.graph_ns += s[0] - self.last[task]
                self.last[task] = s[0]


def summed_since(first: dict, last: dict) -> int:
    """The growth of the runner's threads' totals (``{thread: ns}``: waiting for a CPU, or on one) between
    two readings, summed: a thread made since the first counts from its start (its schedstat starts at 0);
    one gone by the last is not counted."""
    return sum(max(0, w - first.get(t, 0)) for t, w in last.items())


def run(runner: int, report: Path, deadline_s: float | None = None, window_s: float = WINDOW_S,
        graph_limit: float = GRAPH_SHARE, wait_limit: float = RUNNER_WAIT_SHARE,
        run_limit: float = RUNNER_RUN_SHARE) -> int:
    started = time.monotonic()
    pids: set[int] = set()
    acct = Accounting(runner)
    cores = len(os.sched_getaffinity(0))
    window = collections.deque(maxlen=int(window_s / PERIOD_S) + 1)
    # the largest figures of the graph's share and the runner's waiting, and the runner's least running
    worst = {"graph_share": 0.0, "runner_wait_share": 0.0, "runner_run_share": None}
    tripped = False
    buf = b""
    fd = sys.stdin.fileno()
    while True:
        ready, _, _ = select.select([fd], [], [], PERIOD_S)
        if ready:
            chunk = os.read(fd, 4096)
            if not chunk:
                break
            buf += chunk
            *lines, buf = buf.split(b"\n")
            for line in lines:
                pid = int(line)
                pids.add(pid)
                if tripped:
                    demote(pid)
        if os.getppid() != runner:
            break
        acct.read(pids)
        now = time.monotonic()
        window.append((now, acct.graph_ns, acct.waits, acct.runs))      # read() makes new dicts each time
        span = window[-1][0] - window[0][0]
        if span <= 0:
            continue
        graph_share = (window[-1][1] - window[0][1]) / 1e9 / (cores * span)
        wait_share = summed_since(window[0][2], window[-1][2]) / 1e9 / span
        run_share = summed_since(window[0][3], window[-1][3]) / 1e9 / span
        whole = span >= 0.9 * window_s
        if whole:
            worst["graph_share"] = max(worst["graph_share"], graph_share)
            worst["runner_wait_share"] = max(worst["runner_wait_share"], wait_share)
            least = worst["runner_run_share"]
            worst["runner_run_share"] = run_share if least is None else min(least, run_share)
        if tripped:
            continue
        if whole and graph_share >= graph_limit and wait_share >= wait_limit and run_share < run_limit * cores:
            cause = (f"the real-time graph took every core: over {span:.1f} s its SCHED_FIFO threads ran "
                     f"{graph_share:.0%} of {cores} cores while the runner's threads waited {wait_share:.0%} of the time "
                     f"for a CPU and ran {run_share:.1%} of one")
        elif deadline_s is not None and now - started > deadline_s:
            cause = (f"the runner did not end the real-time graph within its deadline of {deadline_s:.0f} s "
                     f"(over the last {span:.1f} s the graph ran {graph_share:.0%} of {cores} cores, the runner's threads "
                     f"waited {wait_share:.0%} of the time for a CPU)")
        else:
            continue
        tripped = True
        threads = sum(demote(p) for p in pids)
        _write(report, {"verdict": f"{cause}; its {threads} threads were demoted to SCHED_OTHER",
                        "graph_share": graph_share, "runner_wait_share": wait_share, "runner_run_share": run_share,
                        "window_s": span, "cores": cores})
    if not tripped:
        _write(report, {"verdict": None, "worst": worst, "cores": cores, "window_s": window_s})
    return 0


def _write(report: Path, data: dict) -> None:
    tmp = report.with_suffix(".tmp")
    tmp.write_text(json.dumps(data))
    os.replace(tmp, report)          # the runner never reads half a verdict


class RealtimeGuard:
    """The guard of one runner (this process) over the real-time processes it starts; ``deadline_s``:
    seconds from now by which the runner will have closed it (None: no deadline).

    ``watch(pid)`` puts a process under it; ``fault()`` is its verdict once it has demoted the graph
    (None before); ``close()`` ends it and returns its figures (``{"verdict": None, "worst": ...}``
    if it never had to act)."""

    def __init__(self, work: Path, deadline_s: float | None = None, window_s: float = WINDOW_S,
                 graph_limit: float = GRAPH_SHARE, wait_limit: float = RUNNER_WAIT_SHARE,
                 run_limit: float = RUNNER_RUN_SHARE):
        self.report = Path(work) / "rt_guard.json"
        top = os.sched_get_priority_max(os.SCHED_FIFO) - 1
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "rehab_bringup.rt_guard", "--runner", str(os.getpid()), "--report", str(self.report),
             "--window", str(window_s), "--graph-share", str(graph_limit), "--wait-share", str(wait_limit),
             "--run-share", str(run_limit)]
            + (["--deadline", str(deadline_s)] if deadline_s is not None else []),
            stdin=subprocess.PIPE, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, process_group=0,
            preexec_fn=lambda: os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(top)))

    def watch(self, pid: int) -> None:
        self.proc.stdin.write(f"{pid}\n".encode())
        self.proc.stdin.flush()

    def fault(self) -> str | None:
        try:
            return json.loads(self.report.read_text()).get("verdict")
        except (OSError, ValueError):
            return None

    def close(self) -> dict:
        if self.proc.stdin and not self.proc.stdin.closed:
            self.proc.stdin.close()
        try:
            self.proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        try:
            return json.loads(self.report.read_text())
        except (OSError, ValueError):
            return {"verdict": None, "worst": None}

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runner", type=int, required=True, help="the pid whose starvation trips the guard")
    ap.add_argument("--report", type=Path, required=True, help="where the verdict and figures go (JSON)")
    ap.add_argument("--deadline", type=float, help="s from the guard's start after which it demotes the graph")
    ap.add_argument("--window", type=float, default=WINDOW_S, help="s the figures are taken over")
    ap.add_argument("--graph-share", type=float, default=GRAPH_SHARE, help="the graph's share of every core that trips")
    ap.add_argument("--wait-share", type=float, default=RUNNER_WAIT_SHARE, help="the runner's waiting share that trips")
    ap.add_argument("--run-share", type=float, default=RUNNER_RUN_SHARE,
                    help="the runner's share of each core below which it trips (with the other two)")
    a = ap.parse_args(argv)
    return run(a.runner, a.report, a.deadline, a.window, a.graph_share, a.wait_share, a.run_share)


if __name__ == "__main__":
    sys.exit(main())
