"""The processes of a session: the installed executables (found as ``ros2 run`` finds them),
started in the caller's scheduler group with the domain lock, watched, asked for their stacks,
and stopped (SIGTERM, then SIGKILL)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from ament_index_python.packages import PackageNotFoundError, get_package_prefix

from . import cleanup
from .errors import SessionError, Starved
from .rt_guard import RealtimeGuard


def executable(pkg: str, exe: str) -> str:
    """``<prefix>/lib/<pkg>/<exe>``, found the way ros2run finds it."""
    try:
        prefix = get_package_prefix(pkg)
    except PackageNotFoundError:
        raise SessionError(f"package {pkg!r} is not on AMENT_PREFIX_PATH; build and source ros2_ws") from None
    path = Path(prefix) / "lib" / pkg / exe
    if not os.access(path, os.X_OK):
        raise SessionError(f"no executable {exe!r} in {path.parent}")
    return str(path)


def clean_stale_shm() -> None:
    """Remove the Fast DDS shared memory of dead processes (a process killed with SIGKILL leaves its own
    in /dev/shm): :func:`cleanup.clean_shm`, which leaves those of live ones alone."""
    cleanup.clean_shm()


def terminate(procs, grace_s: float = 10.0) -> None:
    """SIGTERM every ``Popen`` of ``procs`` still running, then SIGKILL any not gone within ``grace_s``."""
    live = [p for p in procs if p.poll() is None]
    for p in live:
        p.terminate()
    for p in live:
        try:
            p.wait(grace_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def handles_sigusr1(pid: int) -> bool:
    """Whether the process catches SIGUSR1 yet (its default action would kill it)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("SigCgt:"):
                return bool(int(line.split()[1], 16) >> (signal.SIGUSR1 - 1) & 1)
    except (OSError, ValueError, IndexError):
        pass
    return False


def fifo_priority_error(priority: int) -> str | None:
    """Why real-time priority ``priority`` (SCHED_FIFO, 1..99) cannot be given to a process here, or
    None if it can (tried on a throwaway child: the caller's own scheduling is left alone)."""
    lo, hi = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO) - 2
    if not lo <= priority <= hi:
        return (f"a graph's SCHED_FIFO priority is {lo}..{hi}, got {priority} (the real-time guard runs at "
                f"{hi + 1}, above any graph)")
    try:
        subprocess.run([sys.executable, "-c", "pass"], preexec_fn=fifo_preexec(priority), check=True, timeout=30,
                       capture_output=True)
    except (OSError, subprocess.SubprocessError):
        return f"SCHED_FIFO priority {priority} is refused here (it needs root or CAP_SYS_NICE, and an RT budget)"
    return None


def fifo_preexec(priority: int):
    """A ``preexec_fn``: the child (and every thread it starts) runs SCHED_FIFO at ``priority``."""
    def set_priority():
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    return set_priority


class Processes:
    """The processes of one session, by tag, each logging to ``<work>/<tag>.log``. ``priority``: the
    SCHED_FIFO priority of the processes started with ``realtime=True`` (None: the caller's); those
    run under a :class:`~rehab_bringup.rt_guard.RealtimeGuard`, which demotes them if they starve the
    runner or outlive ``deadline_s`` (seconds from the first of them; :meth:`raise_if_starved` then
    fails the session)."""

    def __init__(self, work: Path, env: dict, keep_fds: tuple = (), priority: int | None = None,
                 deadline_s: float | None = None):
        self.work, self.env, self.keep_fds, self.priority = work, env, tuple(keep_fds), priority
        self.deadline_s = deadline_s
        self.procs: list = []          # (tag, Popen, log file)
        self.guard: RealtimeGuard | None = None
        self.guard_figures: dict | None = None

    def log_path(self, tag: str) -> Path:
        return self.work / f"{tag}.log"

    def start(self, pkg: str, exe: str, args: list, tag: str, realtime: bool = False, prefix: tuple = (),
              env: dict | None = None) -> subprocess.Popen:
        """Start ``<pkg> <exe> args`` (resolved as ros2 run does); ``realtime``: at :attr:`priority`;
        ``prefix``: a command that execs it (``ip netns exec NS``: same pid); ``env``: instead of the
        session's.

        Own process group, not own session: a terminal's Ctrl-C reaches only the runner (which stops
        the graph, then the drained recorder), while the processes stay in the caller's scheduler
        autogroup. One session each (setsid) would give every process its own autogroup, and CFS
        then shares the cores between them as between users (README, bench graph).
        """
        path = executable(pkg, exe)
        fifo = fifo_preexec(self.priority) if realtime and self.priority else None
        if fifo and self.guard is None:
            try:
                self.guard = RealtimeGuard(self.work, self.deadline_s)
            except (OSError, subprocess.SubprocessError) as e:
                raise SessionError(f"the real-time guard could not start above priority {self.priority} ({e}); "
                                   f"a graph at SCHED_FIFO does not run without it") from None
        log = open(self.log_path(tag), "w")
        p = subprocess.Popen([*prefix, path, *args], env=env or self.env, stdin=subprocess.DEVNULL, stdout=log,
                             stderr=subprocess.STDOUT, process_group=0, pass_fds=self.keep_fds, preexec_fn=fifo)
        self.procs.append((tag, p, log))
        if fifo:
            try:
                self.guard.watch(p.pid)
            except OSError as e:
                raise SessionError(f"the real-time guard is gone ({e}); a graph at SCHED_FIFO does not run "
                                   f"without it") from None
        return p

    def raise_if_starved(self) -> None:
        """:class:`Starved` with the guard's verdict if it had to demote the real-time processes."""
        verdict = self.guard.fault() if self.guard else None
        if verdict:
            raise Starved(f"{verdict}, and the session failed ({self.states()}; logs in {self.work}); "
                               f"stacks:\n{self.stacks()}")

    def close_guard(self) -> dict | None:
        """End the real-time guard; its figures (None if nothing ran at real-time priority)."""
        if self.guard is not None:
            self.guard_figures = self.guard.close()
            self.guard = None
        return self.guard_figures

    def get(self, tag: str) -> subprocess.Popen:
        return next(p for t, p, _ in self.procs if t == tag)

    def pids(self) -> set:
        """The pids of every process started, running or not (the graph's own, for telling its nodes apart)."""
        return {p.pid for _, p, _ in self.procs}

    def tags(self, exclude: tuple = ()) -> list:
        return [t for t, _, _ in self.procs if t not in exclude]

    def failed(self, exclude: tuple = ()):
        """``(tag, Popen)`` of the first process (not among ``exclude``) that exited non-zero, or None."""
        return next(((t, p) for t, p, _ in self.procs if t not in exclude and p.poll() not in (None, 0)), None)

    def states(self) -> str:
        return ", ".join(f"{t}: {'running' if p.poll() is None else 'exit ' + str(p.returncode)}"
                         for t, p, _ in self.procs)

    def tail(self, tag: str, chars: int = 2000) -> str:
        return self.log_path(tag).read_text(errors="replace")[-chars:]

    def stacks(self, wait_s: float = 2.0) -> str:
        """The Python stacks of the processes still running, as text for an error message:
        ``SIGUSR1`` has faulthandler (registered by runner.run) print them to the process's log."""
        try:
            running = [(t, p, self.log_path(t)) for t, p, _ in self.procs if p.poll() is None]
            start, asked = {}, set()
            for t, p, log in running:
                start[t] = log.stat().st_size
                if handles_sigusr1(p.pid):
                    p.send_signal(signal.SIGUSR1)
                    asked.add(t)
            end = time.monotonic() + wait_s
            texts: dict = {}
            while True:                     # faulthandler writes from the signal handler, at once
                texts = {t: log.read_bytes()[start[t]:].decode(errors="replace")
                         for t, _, log in running if t in asked}
                if time.monotonic() > end or all("File " in x and x.endswith("\n") for x in texts.values()):
                    break
                time.sleep(0.05)
            return "\n".join(f"--- {t} (pid {p.pid}):\n" + (texts[t].strip() or "(none printed)" if t in asked
                                                            else "(still starting: no stack handler yet)")
                             for t, p, _ in running)
        except Exception as e:              # never in the way of the error it decorates
            return f"(stacks unavailable: {e!r})"

    def warnings(self) -> list[str]:
        """Warning lines of the process logs (``tag: line``), which go with the working directory."""
        out = []
        for t, _, _ in self.procs:
            try:
                text = self.log_path(t).read_text(errors="replace")
            except OSError:
                continue
            out += [f"{t}: {line}" for line in text.splitlines() if line.startswith(("warning:", "[WARN]"))]
        return out

    def stop(self, tag: str, timeout: float = 20.0) -> None:
        """SIGTERM one process and wait for it (the recorder closes its file on it)."""
        p = self.get(tag)
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                raise SessionError(f"{tag} did not stop within {timeout} s of SIGTERM") from None

    def terminate(self, exclude: tuple = ()) -> None:
        """Stop the processes still running but those tagged ``exclude`` (SIGTERM, then SIGKILL)."""
        terminate([p for t, p, _ in self.procs if t not in exclude])

    def close(self) -> None:
        """Stop every process still running and close the logs."""
        terminate([p for _, p, _ in self.procs])
        for _, _, log in self.procs:
            log.close()
        self.close_guard()
