"""The machine's ROS_DOMAIN_ID lock: which domains the sessions, benchmarks and tests of this
machine hold, as flocks on files in one directory.

Random domain IDs alone collide, and two graphs on one domain consume each other's messages. A
lock is held for the life of the process that took it (released at exit, even on a crash), and a
child that inherits its descriptor (:func:`domain_lock_fd`) keeps the domain taken until the last
such child exits. A free domain is handed out least recently used first: what a process leaves on
its domain as it goes (a participant still going down, a killed one's until its lease ends) is
then long gone before the domain's next holder looks. The teardown turn
(:mod:`rehab_runtime.teardown`) keeps its per-domain lock files in the same directory.
"""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
import time
from pathlib import Path

#: the domains a session is given (higher ones collide with Linux's ephemeral port range)
DOMAINS = range(1, 102)
#: the domain IDs ROS 2 accepts at all (DDS maps each to UDP ports; above this they overflow)
ROS_DOMAINS = range(0, 233)

_held_locks: dict = {}


class DomainError(RuntimeError):
    """No domain could be taken; the text says which and why."""


def lock_dir() -> Path:
    """Where this machine's sessions, benchmarks and tests keep their per-domain lock files."""
    d = Path(tempfile.gettempdir()) / "rehab-domains"
    d.mkdir(exist_ok=True)
    return d


def _lock(i: int, reentrant: bool = False) -> bool:
    """flock domain ``i`` for this process; ``reentrant``: one this process holds counts as taken."""
    if i in _held_locks:
        return reentrant
    f = open(lock_dir() / f"{i}.lock", "a+")      # not "w": that would empty a holder's record before the flock
    try:
        fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        f.close()
        return False
    _held_locks[i] = f
    # who holds it, for the tools that look for a running session (./rehab topic, ./rehab run): plain lines
    f.seek(0)
    f.truncate()
    f.write(f"pid={os.getpid()}\nprogram={_program()}\nstarted_ns={time.time_ns()}\n")
    f.flush()
    return True


def _program() -> str:
    """The running program's module (``rehab_bringup.session``) or script name."""
    import sys
    main = sys.modules.get("__main__")
    spec = getattr(main, "__spec__", None)
    return spec.name if spec is not None and spec.name else Path(sys.argv[0] if sys.argv else "?").name


def holders() -> dict[int, dict]:
    """The domains another process holds now, each with what its lock file says of the holder (``pid``,
    ``program``, ``started_ns``; empty for a shell's ``./rehab domain``)."""
    out = {}
    for path in sorted(lock_dir().glob("*.lock")):
        if not path.stem.isdigit() or int(path.stem) in _held_locks:
            continue
        try:
            with open(path) as f:
                try:
                    fcntl.flock(f, fcntl.LOCK_SH | fcntl.LOCK_NB)
                except OSError:         # held: read who
                    out[int(path.stem)] = dict(line.split("=", 1) for line in f.read(4096).splitlines()
                                               if "=" in line)
                    continue
                fcntl.flock(f, fcntl.LOCK_UN)
        except OSError:
            continue
    return out


def running_sessions() -> dict[int, dict]:
    """The domains held by a running ``./rehab session`` (``python -m rehab_bringup.session``)."""
    return {d: r for d, r in holders().items() if r.get("program") == "rehab_bringup.session"}


def allocate_domain(prefer: int | None = None) -> int:
    """A ROS_DOMAIN_ID in 1..101 that no other session or test on this machine holds (``prefer``:
    that one, or :class:`DomainError` if another process holds it)."""
    if prefer is not None:
        if prefer not in ROS_DOMAINS:
            raise DomainError(f"ROS_DOMAIN_ID {prefer} is outside {ROS_DOMAINS.start}..{ROS_DOMAINS.stop - 1}, the "
                              f"domains ROS 2 accepts ({DOMAINS.start}..{DOMAINS.stop - 1} also keep clear of "
                              f"Linux's ephemeral ports)")
        if not _lock(prefer, reentrant=True):
            raise DomainError(f"ROS_DOMAIN_ID {prefer} is held by another session or test on this machine")
        return prefer
    ids = list(DOMAINS)
    random.Random(os.getpid() ^ time.monotonic_ns()).shuffle(ids)
    ids.sort(key=last_used)             # stable: among domains never used, the shuffled order
    for i in ids:
        if _lock(i):
            return i
    raise DomainError(f"no free ROS_DOMAIN_ID in {DOMAINS.start}..{DOMAINS.stop - 1} on this machine")


def last_used(i: int) -> int:
    """When (ns since the epoch, from the files' modification times) domain ``i`` was last taken or let
    go, or its last teardown turn ended; 0 if never on this machine."""
    t = 0
    for suffix in (".lock", ".teardown"):
        try:
            t = max(t, os.stat(lock_dir() / f"{i}{suffix}").st_mtime_ns)
        except OSError:
            continue
    return t


def holds(i: int) -> bool:
    """Whether this process holds domain ``i``."""
    return i in _held_locks


def release_domain(i: int) -> None:
    """Let go of domain ``i`` (a child holding its descriptor keeps it taken), noting when: the next
    allocation hands it out last (:func:`last_used`)."""
    f = _held_locks.pop(i, None)
    if f:
        try:
            f.write(f"released_ns={time.time_ns()}\n")
            f.flush()
        except OSError:
            pass
        f.close()


def domain_lock_fd(i: int) -> int:
    """The descriptor of this process's lock on domain ``i``, for ``Popen(pass_fds=...)``: a child
    holding it keeps the domain taken until it exits, so processes left behind by a killed session
    or benchmark are never joined by the next run."""
    return _held_locks[i].fileno()


#: the descriptor a shell holds its domain lock on (``./rehab domain``): high, out of a user's way
SHELL_FD = 199


def shell_code(i: int) -> str:
    """Shell code that takes domain ``i``'s lock for the shell that evaluates it (on descriptor
    :data:`SHELL_FD`, which every process the shell starts inherits: the domain stays taken while the
    shell or any of them lives) and exports it, or fails naming the domain."""
    import shlex
    path = shlex.quote(str(lock_dir() / f"{i}.lock"))
    why = shlex.quote(f"error: ROS_DOMAIN_ID {i} is held by another session or test on this machine")
    return (f"exec {SHELL_FD}>>{path} && flock -n {SHELL_FD} && export ROS_DOMAIN_ID={i} "
            f"ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST || {{ echo {why} >&2; false; }}")


def main(argv=None) -> int:
    """``./rehab domain [N]``: print the shell code that takes a free domain (or ``N``) for the
    calling shell, the way a session does for its processes (``eval "$(./rehab domain)"``)."""
    import argparse
    import sys
    ap = argparse.ArgumentParser(prog="rehab domain", description='print the shell code that takes a free '
                                 'ROS_DOMAIN_ID (or DOMAIN) for the calling shell: eval "$(./rehab domain)"')
    ap.add_argument("domain", nargs="?", type=int, help="this ROS_DOMAIN_ID (default: a free one)")
    a = ap.parse_args(argv)
    try:
        i = allocate_domain(a.domain)
    except DomainError as e:
        print("false")          # what the shell evaluates: the error itself is said once, here
        print(f"error: {e}", file=sys.stderr)
        return 1
    release_domain(i)          # the shell takes it next (flock -n: it fails, naming it, if someone came between)
    print(shell_code(i))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
