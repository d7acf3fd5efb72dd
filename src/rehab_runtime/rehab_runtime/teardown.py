"""The teardown of a process's DDS participant, one process of a domain at a time (the teardown turn).

Fast DDS 2.14.5 as built for these wheels can spin forever destroying a participant while a
discovery callback is in flight (:func:`participant_teardown_turn` says why); every process of the
graph, the session supervisor, the benchmarks and the test fixtures destroy their nodes through
:func:`teardown`.
"""
from __future__ import annotations

import contextlib
import faulthandler
import fcntl
import json
import os
import sys
import time

from .domains import lock_dir


def teardown(executor, nodes, identity: dict | None = None, exit_on_hang: bool = False,
             alone_within: float | None = None) -> None:
    """Stop ``executor`` (it releases every callback and in-use handle), then destroy ``nodes``:
    in this order the entities go while the context is up, not later from the executor's destructor.

    The destruction of the process's DDS participant (with its last node) waits its turn among the
    processes of the domain on this machine (:func:`participant_teardown_turn`). ``identity``: from
    :func:`participant_identity`, taken while the context was up (after SIGTERM it is not).
    ``exit_on_hang``: a destruction still going after ``TURN_DESTROY_S`` ends the process (an
    executable's choice; elsewhere the stack is printed and the wait goes on).
    ``alone_within``: first wait up to that many seconds until no other participant is left in the
    graph (a caller that has ended every other process of the domain: a departure still on its way
    would be a discovery callback in flight), then the margin; past it, go ahead.
    """
    if alone_within is not None:
        wait_until_alone(nodes, identity, alone_within)
    if executor is not None:
        if not executor.shutdown(timeout_sec=10.0):
            print("warning: the executor did not stop within 10 s", file=sys.stderr)
    with participant_teardown_turn(nodes, identity, exit_on_hang):
        for n in nodes:
            n.destroy_node()


#: bounds of a teardown turn (wall seconds): waiting for the lock, for the previous holder's
#: participant to leave this one's graph, the margin after it left, and destroying the participant
TURN_LOCK_S, TURN_DEPART_S, TURN_MARGIN_S, TURN_DESTROY_S = 15.0, 3.0, 0.05, 8.0


def participant_identity(nodes) -> dict:
    """``{"domain": id, "prefix": hex}`` of the DDS participant under ``nodes`` (the 12-byte GUID
    prefix its endpoints share), or the part of it that can still be read."""
    out: dict = {}
    for n in nodes:
        try:
            out.setdefault("domain", n.context.get_domain_id())
            me = (n.get_name(), n.get_namespace())
            for topic, _ in n.get_publisher_names_and_types_by_node(*me):
                for info in n.get_publishers_info_by_topic(topic):
                    if (info.node_name, info.node_namespace) == me:
                        out["prefix"] = bytes(info.endpoint_gid[:12]).hex()
                        return out
        except Exception:         # destroyed, or its context shut down
            continue
    return out


def wait_until_alone(nodes, identity: dict | None, timeout: float) -> bool:
    """Wait up to ``timeout`` s until the graph ``nodes`` see holds no endpoint of another
    participant, then :data:`TURN_MARGIN_S`; whether it came to that."""
    mine = (identity or {}).get("prefix") or participant_identity(nodes).get("prefix")
    end = time.monotonic() + timeout
    while True:
        seen = _prefixes_in_graph(nodes)
        if seen is None:
            return False
        if not seen - {mine}:
            time.sleep(TURN_MARGIN_S)     # the last departure's own callback
            return True
        if time.monotonic() > end:
            return False
        time.sleep(0.005)


def _prefixes_in_graph(nodes) -> set | None:
    """GUID prefixes of every endpoint (hidden ones too) the first usable node sees; None if none can look."""
    for n in nodes:
        try:
            seen = set()
            for topic, _ in n.get_topic_names_and_types(no_demangle=True):
                for info in (n.get_publishers_info_by_topic(topic, no_mangle=True)
                             + n.get_subscriptions_info_by_topic(topic, no_mangle=True)):
                    seen.add(bytes(info.endpoint_gid[:12]).hex())
            return seen
        except Exception:
            continue
    return None


def _take_turn(nodes, me: dict):
    """Lock this domain's teardown turn, wait for the previous holder to be gone, record ``me``;
    returns the locked file (or None, having said why on stderr: then it goes ahead without one)."""
    domain = me.get("domain", os.environ.get("ROS_DOMAIN_ID") or 0)
    path = lock_dir() / f"{domain}.teardown"
    try:
        f = open(path, "a+")
    except OSError as e:
        print(f"warning: no teardown turn ({e}); destroying the participant anyway", file=sys.stderr)
        return None
    try:
        end = time.monotonic() + TURN_LOCK_S
        while True:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > end:
                    print(f"warning: {path} still locked after {TURN_LOCK_S} s; destroying the participant "
                          "anyway", file=sys.stderr)
                    break
                time.sleep(0.005)
        f.seek(0)
        try:
            prev = json.loads(f.read() or "{}")
        except ValueError:
            prev = {}
        prev = prev if isinstance(prev, dict) else {}
        released = prev.get("released")
        # CLOCK_MONOTONIC is one clock for every process of the machine
        recent = not isinstance(released, (int, float)) or time.monotonic() - released < TURN_DEPART_S
        gone = prev.get("prefix")
        if recent and gone and gone != me.get("prefix"):
            end = time.monotonic() + TURN_DEPART_S
            while True:
                seen = _prefixes_in_graph(nodes)
                if seen is None:          # no graph to look at (after SIGTERM): a longer margin
                    time.sleep(10 * TURN_MARGIN_S)
                    break
                if gone not in seen:
                    time.sleep(TURN_MARGIN_S)     # its participant's own removal is the last callback
                    break
                if time.monotonic() > end:
                    print(f"warning: the participant {gone} of pid {prev.get('pid')} was still in the graph after "
                          f"{TURN_DEPART_S} s; destroying this one anyway", file=sys.stderr)
                    break
                time.sleep(0.005)
        elif recent and not gone and prev:
            time.sleep(10 * TURN_MARGIN_S)        # a predecessor that could not say who it was
        _record(f, me | {"pid": os.getpid()})
        return f
    except Exception as e:        # the turn is a workaround: never the reason a process cannot exit
        print(f"warning: teardown turn failed ({e!r}); destroying the participant anyway", file=sys.stderr)
        f.close()
        return None


def _record(f, what: dict) -> None:
    f.seek(0)
    f.truncate()
    f.write(json.dumps(what))
    f.flush()


@contextlib.contextmanager
def participant_teardown_turn(nodes, identity: dict | None = None, exit_on_hang: bool = False):
    """Hold this domain's teardown lock (an flock on this machine) while the body destroys the
    process's DDS participant, having waited until the previous holder's participant has left.

    Why: Fast DDS 2.14.5 as built for these wheels can spin forever in the first step of destroying
    a participant, ``DomainParticipant::set_listener(nullptr)``, when a discovery callback is
    running at that moment: built without ``pthread_cond_clockwait``, its unbounded wait returns at
    once without releasing the mutex the callback needs to finish, and loops. Discovery callbacks
    run when another participant of the domain changes, as when all of a graph's processes exit
    together at the end of a session. One at a time, each after its predecessor's departure has
    reached it, none is in flight. Every wait is bounded (``TURN_*``; past one it goes ahead and
    says so on stderr), and a destruction still going after ``TURN_DESTROY_S`` prints the Python
    stack to stderr (and with ``exit_on_hang`` ends the process, releasing the lock).
    """
    if not nodes:
        yield
        return
    me = dict(identity or {})
    if "prefix" not in me:          # not taken earlier (run() takes it before a SIGTERM can come)
        me = participant_identity(nodes) | me
    f = _take_turn(nodes, me)
    faulthandler.dump_traceback_later(TURN_DESTROY_S, exit=exit_on_hang)
    try:
        yield
    finally:
        faulthandler.cancel_dump_traceback_later()
        if f is not None:
            try:
                _record(f, me | {"pid": os.getpid(), "released": time.monotonic()})
            except OSError:
                pass
            f.close()       # releases the lock
