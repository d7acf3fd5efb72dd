"""The session's own node: it hears the trial summaries and events, every node's final
diagnostics and the recorder's progress, and tells the session when the graph is done."""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from std_msgs.msg import Bool, String

from rehab_runtime import msgs, topics, trust
from rehab_runtime.base import SESSION_COMPLETE

#: how long (steady s) an endpoint may stay without a node name before it counts as a stranger
UNNAMED_S = 2.0
#: real time: how long (steady s) a node's 1 Hz diagnostics may pause before it counts as silent (a
#: stalled or stopped process)
SILENT_S = 2.5


def level_of(level) -> int:
    """A DiagnosticStatus level as an int (rclpy gives ``bytes``)."""
    return int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)


class SessionSupervisor(Node):
    """The session's observer of the graph. ``summaries``: the trial summaries
    (``TrialSummary.to_json`` dicts), one per trial index in ``1..trials``, in arrival order;
    ``events``: the first arrival of each trial event (steady seconds, values); ``diagnostics``: each
    node's last status values (``message``, ``level`` included); ``recorded``: the recorder's
    per-topic counts; ``rejected``: messages on trial_summary it did not take, by reason;
    ``conflicts``: trial indices for which a second, different summary arrived (two publishers
    claim that trial); ``foreign``: ``{topic: node names}`` of every publisher on a graph topic that
    is not the graph's own (:data:`rehab_runtime.topics.PUBLISHERS`), as seen by a poll every
    ``poll_s`` seconds; ``intruders``: ``{topic: how many}`` publishers beyond the graph's own that
    reach the supervisor's own subscriptions (inside the graph's partition: their summaries and events
    would count); ``silent``: real time (``periodic``), ``{node: longest pause s}`` of the nodes whose
    periodic diagnostics paused for more than ``SILENT_S`` before their end (``nodes``: those that send
    them; one not heard since the first of them began counts as well). ``kwargs`` go to
    :class:`rclpy.node.Node` (``context=``)."""

    def __init__(self, *, trials: int, with_recorder: bool, poll_s: float = 0.2, periodic: bool = False,
                 nodes=(), **kwargs):
        super().__init__("session_supervisor", **kwargs)
        self.trials = trials
        self._by_index: dict = {}        # trial index → its summary, in arrival order
        self.rejected: dict = {}
        self.conflicts: list = []
        self.foreign: dict = {}
        self.intruders: dict = {}
        self.silent: dict = {}
        self._periodic = periodic
        self._periodic_nodes = set(nodes)   # fully qualified: those expected to send periodic diagnostics
        self._heard: dict = {}            # node → steady s of its last periodic diagnostics (None: it has ended)
        self._first_periodic = None       # steady s of the first periodic diagnostics of any node
        self.events: dict = {}
        self.diagnostics: dict = {}
        self.recorded: dict = {}
        # what the session trusts: no stranger may reach these (look_for_strangers)
        self._trusted = {
            topics.TRIAL_SUMMARY: self.create_subscription(DiagnosticStatus, topics.TRIAL_SUMMARY,
                                                           self.summary_callback, topics.GRAPH_QOS),
            topics.TRIAL_EVENT: self.create_subscription(DiagnosticStatus, topics.TRIAL_EVENT, self.event_callback,
                                                         topics.GRAPH_QOS)}
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diagnostics_callback, topics.GRAPH_QOS)
        if with_recorder:
            self.create_subscription(String, topics.RECORDER_STATUS, self.recorder_callback, 10)
        # the session's e-stop: a process of the graph lost, every other node stops (README: safety)
        self._e_stop = self.create_publisher(Bool, topics.E_STOP, topics.COMMAND_QOS)
        self._unnamed: dict = {}          # endpoint GID → when it was first seen without a node name
        self.create_timer(poll_s, self.look_for_strangers, clock=Clock(clock_type=ClockType.STEADY_TIME))

    @property
    def summaries(self) -> list:
        return list(self._by_index.values())

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def summary_callback(self, m: DiagnosticStatus):
        summary = msgs.status_values(m).get("json")
        index = summary.get("index") if isinstance(summary, dict) else None
        if not isinstance(index, int) or isinstance(index, bool) or not isinstance(summary.get("tracking_error"), list):
            self._reject("not a trial summary")
        elif not 1 <= index <= self.trials:
            self._reject(f"trial index outside 1..{self.trials}")
        elif index in self._by_index:
            self._reject("a second summary for a trial")
            if summary != self._by_index[index] and index not in self.conflicts:
                self.conflicts.append(index)
        else:
            self._by_index[index] = summary

    def look_for_strangers(self) -> None:
        """Record every publisher of a graph topic that is not the graph's own node for it
        (:func:`rehab_runtime.trust.strangers`; a nameless endpoint counts once it has stayed so for
        ``UNNAMED_S``), and every publisher beyond the graph's own that reaches the supervisor's own
        subscriptions (``intruders``)."""
        now = time.monotonic()
        for topic in topics.PUBLISHERS:
            name = self.resolve_topic_name(topic)
            for who in trust.strangers(self, topic, self._unnamed, now, UNNAMED_S):
                names = self.foreign.setdefault(name, [])
                if who not in names:
                    names.append(who)
                    self.get_logger().warning(f"a publisher outside the graph on {name}: {who}")
        for name, at in self._heard.items():
            if at is not None:
                self._silence(name, now - at)
        if self._first_periodic is not None:    # a node silent since the others began (configured together)
            for name in self._periodic_nodes - set(self._heard):
                self._silence(name, now - self._first_periodic)
        for topic, sub in self._trusted.items():
            if extra := trust.matched_beyond_own(sub, topic):
                name = self.resolve_topic_name(topic)
                self.intruders[name] = max(extra, self.intruders.get(name, 0))

    def event_callback(self, m: DiagnosticStatus):
        # first arrival of each kind (start/end of every trial, session_end), on the steady clock
        self.events.setdefault(m.message, (time.monotonic(), msgs.status_values(m)))

    def _silence(self, name: str, gap: float) -> None:
        if gap > SILENT_S and gap > self.silent.get(name, 0.0):
            if name not in self.silent:
                self.get_logger().warning(f"{name} silent for {gap:.1f} s (no periodic diagnostics: its process "
                                          f"stalled or stopped)")
            self.silent[name] = round(gap, 2)

    def diagnostics_callback(self, arr: DiagnosticArray):
        # a node's final status (session complete, or its error) is the last it sends
        now = time.monotonic()
        for st in arr.status:
            values = msgs.status_values(st)
            self.diagnostics[st.name] = values | {"message": st.message, "level": level_of(st.level)}
            if self._periodic and self._heard.get(st.name, 0.0) is not None:
                if "rate_hz" in values:          # a periodic one (real time, 1 Hz)
                    self._first_periodic = self._first_periodic or now
                    self._silence(st.name, now - self._heard.get(st.name, self._first_periodic))
                    self._heard[st.name] = now
                else:                            # its last: its end, its error or its stop
                    self._heard[st.name] = None

    def recorder_callback(self, m: String):
        self.recorded = msgs.recorded_counts(m)

    def e_stop(self, why: str) -> None:
        """Trigger the e-stop on the graph (every node latches it)."""
        self.get_logger().error(f"e-stop: {why}")
        self._e_stop.publish(Bool(data=True))

    def final(self, names) -> bool:
        """Every node in ``names`` (fully qualified) has sent its end-of-session diagnostics."""
        return all(self.diagnostics.get(n, {}).get("message") == SESSION_COMPLETE for n in names)
