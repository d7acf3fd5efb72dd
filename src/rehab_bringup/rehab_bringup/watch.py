"""A session's trials phase: the supervisor spun until the graph is done, and the way a lost process
becomes the session's fault; the recorder's drain at the end."""
from __future__ import annotations

import sys
import time

from rehab_bag.check import published_counts
from rehab_runtime import topics

from .errors import GraphFault, SessionError
from .states import NodeState, said_nothing_more

#: wall seconds a process may take to exit beyond its linger once the session is complete
EXIT_GRACE_S = 10.0
#: wall seconds the graph may have exited without every result before the session gives up
EXITED_WITHOUT_RESULTS_S = 3.0
#: wall seconds the recorder's counts may stand still (and in all) while it drains its queues
DRAIN_STILL_S, DRAIN_MAX_S = 3.0, 120.0
#: s the rest of the graph runs on in its safe state after a process of it ended early (recorded)
FAULT_HOLD_S = 2.0


def print_trial(t: dict, trials: int, elapsed_s: float, robot: str = "") -> None:
    e = t["tracking_error"]
    w = "-" if t["w"] is None else f"{t['w']:.3f}"
    # one write: several robots' threads print at once
    sys.stdout.write(f"{robot + ': ' if robot else ''}trial {t['index']}/{trials}: w = {w}  q_e(T) = "
                     f"[{e[0]:.4f}, {e[1]:.4f}] rad  ({elapsed_s:.1f} s)\n")
    sys.stdout.flush()


def strangers(foreign: dict) -> str:
    """``{topic: [node, ...]}`` of publishers outside the graph, in words."""
    return "; ".join(f"{t} from {', '.join(names)}" for t, names in sorted(foreign.items()))


def refuse_intruders(sup) -> None:
    """:class:`SessionError` if a publisher beyond the graph's own reaches the supervisor's own
    subscriptions: its summaries, events or counts would pass for the graph's."""
    if sup.intruders:
        raise SessionError("a publisher outside the graph reaches the session's own subscriptions, inside the "
                           "graph's partition: " + "; ".join(f"{t} ({n} beyond the graph's own)" for t, n in
                                                             sorted(sup.intruders.items()))
                           + f" ({strangers(sup.foreign) or 'not named by the graph API yet'})")


def node_words(sup, nodes) -> str:
    """What the nodes' last diagnostics say of an error or an early stop, as words for an error."""
    said = [f"{n}: {d['message']}" for n in nodes if (d := sup.diagnostics.get(n)) and not said_nothing_more(d)]
    return ("; ".join(said) + "; ") if said else ""


def hold_safe_state(sup, spin, seconds: float) -> None:
    """After a process of the graph ended early (and the session's e-stop): the others go on in their
    safe state (the plant in its protective stop) for ``seconds``, recorded, so the bag shows the
    stop; spinning the supervisor."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        spin()


class GraphWatch:
    """Spin the supervisor until every trial summary and every node's final status is in and the
    graph's processes (``graph``: their tags) have exited; :class:`SessionError` naming the cause
    otherwise (``strict``: also as soon as a publisher outside the graph shows up on a graph topic).
    ``poll``: called on every turn (the plug-ins'); ``skip``: tags whose failure is not the graph's."""

    def __init__(self, sc, sup, spin, procs, nodes: list, graph: list, *, timeout: float, t0: float,
                 quiet: bool, strict: bool = False, robot: str = "", poll=(), skip: tuple = ()):
        self.sc, self.sup, self.spin, self.procs, self.nodes, self.graph = sc, sup, spin, procs, nodes, graph
        self.timeout, self.t0, self.quiet, self.strict, self.robot = timeout, t0, quiet, strict, robot
        self.poll, self.skip = tuple(poll), tuple(skip)
        self.shown = 0
        self.all_exited_at = self.complete_at = self.early_at = None
        # every result is in: a node then only lingers (graph.linger) until its messages are acknowledged
        self.exit_within = sc.values["graph.linger"] + EXIT_GRACE_S

    def run(self) -> None:
        while not self.turn():
            pass

    def turn(self) -> bool:
        """One turn of the loop; True once the session is complete and its graph has exited."""
        self.spin()
        self.procs.raise_if_starved()
        for poll in self.poll:
            poll()
        self._show_trials()
        complete = len(self.sup.summaries) >= self.sc.trials and self.sup.final(self.nodes)
        self._refuse_strangers(complete)
        if complete:
            self.complete_at = self.complete_at or time.monotonic()
        self._fault_if_lost(complete)
        if self._exited():
            if complete:
                return True
            self._give_up_without_results()
        self._give_up_if_late()
        return False

    def _exited(self) -> bool:
        return all(self.procs.get(t).poll() == 0 for t in self.graph)

    def _show_trials(self) -> None:
        while self.shown < len(self.sup.summaries):
            if not self.quiet:
                print_trial(self.sup.summaries[self.shown], self.sc.trials, time.monotonic() - self.t0, self.robot)
            self.shown += 1

    def _refuse_strangers(self, complete: bool = False) -> None:
        sup = self.sup
        if complete and self.complete_at is None:       # the session's results are in: who is still there
            sup.names.confirm_impostors()
            sup.names.look_for_names()
        if sup.conflicts:
            raise SessionError(f"two different summaries of trial {sup.conflicts[0]} arrived: more than the graph's "
                               f"controller publishes trial_summary ({strangers(sup.foreign) or 'no stranger seen'})")
        refuse_intruders(sup)
        names = sup.names
        if self.strict and names.service_clients:
            raise SessionError("a client of a graph node's parameter or lifecycle service outside the session "
                               "(--strict): " + ", ".join(f"{s} from {', '.join(w)}"
                                                          for s, w in sorted(names.service_clients.items())))
        if self.strict and names.other_namespaces:
            raise SessionError("graph topics under a namespace that is no robot of this session (--strict): " + ", ".join(
                f"{t} from {', '.join(w) or 'a publisher not named yet'}" for t, w in sorted(names.other_namespaces.items())))
        if self.strict and sup.foreign:
            raise SessionError(f"a publisher outside the graph (--strict): {strangers(sup.foreign)}")
        if self.strict and names.impostors:
            raise SessionError("another node carries a graph node's name (--strict): " + ", ".join(
                f"{n} ({k} other)" for n, k in sorted(names.impostors.items())) + " (a parameter set or service "
                "call to that name may reach it; stop it, or run this session on another domain)")

    def _fault_if_lost(self, complete: bool) -> None:
        procs, sup = self.procs, self.sup
        failed = procs.failed(exclude=self.skip)      # a viewer's process is not the graph's
        early = None if complete else next((t for t in self.graph if procs.get(t).poll() == 0), None)
        if early is not None:
            self.early_at = self.early_at or time.monotonic()
        # a node that said it stops before the end (a signal, a shutdown) is a fault at once, not 3 s after its exit
        quitting = not complete and any(sup.state(n) is NodeState.STOPPED_EARLY for n in self.nodes)
        late = early is not None and time.monotonic() - self.early_at > EXITED_WITHOUT_RESULTS_S
        if (failed or quitting or late) and not self._exited():
            sup.e_stop(f"process {failed[0]} exited with {failed[1].returncode}" if failed else
                       node_words(sup, self.nodes).rstrip("; ") or f"process {early} exited before the session's end")
            self._fault(quitting)

    def _fault(self, quitting: bool) -> None:
        """The graph lost a process: the rest hold their safe state (recorded), then :class:`GraphFault`."""
        procs, sup = self.procs, self.sup
        tag = cause(self.spin, procs, self.graph, quitting)
        p = procs.get(tag) if tag else None
        how = ("did not exit" if p is None else f"exited with {p.returncode}" if p.returncode
               else "exited before the session's end")
        hold_safe_state(sup, self.spin, FAULT_HOLD_S)        # whatever it was, the rest of the graph holds
        said = node_words(sup, self.nodes)
        if sup.foreign:     # named by now, where a node that failed at its first match could not yet
            said += f"publishers outside the graph: {strangers(sup.foreign)}; "
        if tag is None:
            raise GraphFault(f"{said}a node stopped before the session's end and its process {how} "
                             f"({procs.states()}; logs in {procs.work})")
        raise GraphFault(f"{said}process {tag} {how} ({procs.states()}); its log "
                         f"({procs.log_path(tag)}) ends:\n{procs.tail(tag)}")

    def _give_up_without_results(self) -> None:
        self.all_exited_at = self.all_exited_at or time.monotonic()
        if time.monotonic() - self.all_exited_at > EXITED_WITHOUT_RESULTS_S:   # nothing more can come
            missing = [n for n in self.nodes if not self.sup.final([n])]
            raise SessionError(f"the graph exited with {len(self.sup.summaries)}/{self.sc.trials} trial summaries "
                               f"and without the end-of-session status of {missing or 'none'}; "
                               f"logs in {self.procs.work}")

    def _give_up_if_late(self) -> None:
        procs = self.procs
        stuck = [t for t in self.graph if procs.get(t).poll() is None]
        if self.complete_at and stuck and time.monotonic() - self.complete_at > self.exit_within:
            raise SessionError(f"{', '.join(stuck)} did not exit within {self.exit_within:.0f} s of the end of the "
                               f"session ({procs.states()}; logs in {procs.work}); stacks:\n{procs.stacks()}")
        if time.monotonic() - self.t0 > self.timeout:
            raise SessionError(f"session did not finish within {self.timeout} s ({procs.states()}; "
                               f"{len(self.sup.summaries)}/{self.sc.trials} trial summaries received; logs in "
                               f"{procs.work}); stacks:\n{procs.stacks()}")


def cause(spin, procs, graph, quitting: bool) -> str | None:
    """The process whose loss is the fault: when a node said it stops before the end, the process
    that then exits 0 (a neighbour it takes with it may fail first: a controller that fails on the
    plant's stop); otherwise the first that failed, or one that exited 0 early. Waits at most
    ``EXITED_WITHOUT_RESULTS_S`` for it; None if none exited."""
    give_up = time.monotonic() + EXITED_WITHOUT_RESULTS_S
    while True:
        early = next((t for t in graph if procs.get(t).poll() == 0), None)
        failed = procs.failed()
        if early is not None and (quitting or failed is None):
            return early
        if time.monotonic() > give_up or (failed is not None and not quitting):
            return failed[0] if failed else early
        spin()


def way_down_counts(log: list, before: dict | None = None) -> dict:
    """``{topic: messages}`` the bag must hold on the nodes' ``~/transition_event`` once the deactivations
    in the lifecycle manager's ``log`` are in: rcl_lifecycle publishes two per transition carried out (into
    its intermediate state, then into its goal), on top of ``before`` (the recorder's counts of those
    topics as the way down began: the bring-up's, which a namespaced node's discovery may or may not
    have let it hear). No counted publisher sends them, so a drain that waits for the way down needs these."""
    before = before or {}
    out: dict = {}
    for t in log:
        if t["ok"] and t["transition"] == "deactivate":
            topic = f"{t['node']}/transition_event"
            out[topic] = out.get(topic, before.get(topic, 0)) + 2
    return out


def drain(want: dict, recorded, spin, procs, tag: str, reports, owner: bool = True) -> tuple[float, dict]:
    """Spin until the recorder (``procs``' ``tag``) reports ``recorded()`` ≥ ``want`` (``{topic:
    messages}``) on every topic, or it has nothing more to write: its counts stood still for
    DRAIN_STILL_S while it kept reporting (``reports()``: how many reports heard so far; a recorder
    that a busy machine stalls reports nothing, and is waited for). DRAIN_MAX_S in all; with ``want``
    empty, until its counts stand still. Only ``want``'s topics count as its counts (a recorder shared
    with other robots' graphs never stands still as a whole). ``owner``: this thread owns ``procs``
    (checks the real-time guard); a robot's thread of several does not. Returns ``(seconds taken,
    {topic: [recorded, sent]} of what the bag lacks)``: a loss the caller must name, never pass over."""
    t_drain = last_change = time.monotonic()
    seen, heard = None, reports()
    recorder = procs.get(tag)
    counts = (lambda: {t: recorded().get(t, 0) for t in want}) if want else (lambda: dict(recorded()))
    while (not want or any(recorded().get(t, 0) < n for t, n in want.items())) and recorder.poll() is None:
        spin()
        if owner:
            procs.raise_if_starved()
        if (now := counts()) != seen:
            seen, last_change, heard = now, time.monotonic(), reports()
        elif time.monotonic() - t_drain > DRAIN_MAX_S:
            break
        elif (time.monotonic() - last_change > DRAIN_STILL_S
              and reports() - heard >= DRAIN_STILL_S / topics.RECORDER_STATUS_PERIOD_S / 2):
            break
    got = recorded()
    return time.monotonic() - t_drain, {t: [got.get(t, 0), n] for t, n in sorted(want.items()) if got.get(t, 0) < n}


def lacks(missing: dict) -> str:
    """One line naming what a bag lacks (:func:`drain`'s second value)."""
    return ("the bag lacks messages the graph sent: "
            + "; ".join(f"{t} ({got} of {sent})" for t, (got, sent) in missing.items()))


def drain_graph(sup, spin, procs, tag: str, manager=None, before: dict | None = None) -> tuple[float, dict]:
    """Let the recorder catch up with the graph (it may lag) before it is stopped: until it has
    written every message the nodes report (and the way down ``manager`` carried out, on top of the
    recorder's counts ``before`` it), or its counts stand still: :func:`drain`'s ``(seconds, missing)``."""
    want = published_counts(sup.diagnostics) | (way_down_counts(manager.log, before) if manager is not None else {})
    return drain(want, lambda: sup.recorded, spin, procs, tag, lambda: sup.recorder_reports)
