"""The session's own node: it hears the trial summaries and events, every node's final
diagnostics and the recorder's progress, and tells the session when the graph is done."""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rehab_interfaces.msg import TrialCommand, TrialEvent, TrialSummary
from std_msgs.msg import Bool, Empty

from rehab_runtime import msgs, topics, trust, typed

from .names import UNNAMED_S, GraphNames
from .states import NodeState, node_state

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
    ``poll_s`` seconds (``mode``: the graph's, for the publishers that are its own in one mode only);
    ``intruders``: ``{topic: how many}`` publishers beyond the graph's own that reach the
    supervisor's own subscriptions (inside the graph's partition: their summaries, events, diagnostics
    or recorder counts would count); ``unheard``: ``{operator topic: node names}`` of publishers the
    graph cannot hear (outside its partition: an e-stop button without the profile); ``silent``: real
    time (``periodic``), ``{node: longest pause s}`` of the nodes whose periodic diagnostics paused for
    more than ``SILENT_S`` before their end, timed by their own stamps, and for a node not heard at
    all since :meth:`expect_periodic`, by this node's steady clock. ``recorder_status``: the topic of
    a recorder outside this node's namespace (one for several robots); default the recorder's own
    beside it. ``kwargs`` go to :class:`rclpy.node.Node` (``context=``, ``namespace=``: the robot's)."""

    def __init__(self, *, trials: int, with_recorder: bool, poll_s: float = 0.2, periodic: bool = False,
                 mode: str | None = None, recorder_status: str | None = None, robots: tuple = (),
                 own_pids=None, **kwargs):
        super().__init__("session_supervisor", **kwargs)
        self.trials = trials
        self.mode = mode
        self._poll_s = poll_s
        self._by_index: dict = {}        # trial index → its summary, in arrival order
        self.periods: dict = {}          # trial index → the duration it ran (s), from its summary
        self.rejected: dict = {}
        self.conflicts: list = []
        self.foreign: dict = {}
        self.intruders: dict = {}
        self.unheard: dict = {}
        self.silent: dict = {}
        self._periodic = periodic
        self._heard: dict = {}            # node → (steady s received, its stamp ns) of its last periodic diagnostics
        self._ended: set = set()          # nodes whose last diagnostics (end, error, stop) are in
        self._since: dict = {}            # node → steady s from which it is expected to send them
        self._last_poll = None
        self.events: dict = {}
        self.diagnostics: dict = {}
        self.recorded: dict = {}
        self.recorder_reports = 0           # the recorder's status messages heard
        own = lambda t: len(topics.own_publishers(t, mode))  # noqa: E731
        # what the session trusts, with how many publishers it takes: no stranger may reach these
        self._trusted = {
            topics.TRIAL_SUMMARY: (self.create_subscription(TrialSummary, topics.TRIAL_SUMMARY,
                                                            self.summary_callback, topics.GRAPH_QOS),
                                   own(topics.TRIAL_SUMMARY)),
            topics.TRIAL_EVENT: (self.create_subscription(TrialEvent, topics.TRIAL_EVENT, self.event_callback,
                                                          topics.GRAPH_QOS), own(topics.TRIAL_EVENT)),
            topics.DIAGNOSTICS: (self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS,
                                                          self.diagnostics_callback, topics.GRAPH_QOS),
                                 own(topics.DIAGNOSTICS))}
        if with_recorder:
            self._trusted[recorder_status or topics.RECORDER_STATUS] = (
                self.create_subscription(DiagnosticStatus, recorder_status or topics.RECORDER_STATUS, self.recorder_callback,
                                         10), 1)
        # operators' topics: whoever publishes them must be heard (listened to here only to count matches)
        self._operators = {t: self.create_subscription(ty, t, lambda m: None, topics.COMMAND_QOS)
                           for t, ty in ((topics.E_STOP, Bool), (topics.SAFETY_RESET, Empty),
                                         (topics.TRIAL_COMMAND, TrialCommand))}
        # the session's e-stop: a process of the graph lost, every other node stops (README: safety)
        self._e_stop = self.create_publisher(Bool, topics.E_STOP, topics.COMMAND_QOS)
        self._unnamed: dict = {}          # endpoint GID → when it was first seen without a node name
        # who else on the domain carries the graph's names: nodes, topics under other namespaces, clients
        self.names = GraphNames(self, robots, own_pids, self._unnamed)
        self._unheard_at: dict = {}       # operator topic → since when it has publishers it does not hear
        self.create_timer(poll_s, self.look_for_strangers, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def expect_periodic(self, names) -> None:
        """Real time: the nodes ``names`` (fully qualified) are up (configured and active) from now on:
        one that sends no periodic diagnostics for ``SILENT_S`` from here is silent."""
        now = time.monotonic()
        for n in names:
            self._since.setdefault(n, now)

    @property
    def summaries(self) -> list:
        return list(self._by_index.values())

    def _reject(self, why: str) -> None:
        self.rejected[why] = self.rejected.get(why, 0) + 1

    def summary_callback(self, m: TrialSummary):
        summary = typed.summary_dict(m)
        index = summary["index"]
        if summary["tracking_error"] is None:
            self._reject("a trial summary without its tracking error")
        elif not 1 <= index <= self.trials:
            self._reject(f"trial index outside 1..{self.trials}")
        elif index in self._by_index:
            self._reject("a second summary for a trial")
            if summary != self._by_index[index] and index not in self.conflicts:
                self.conflicts.append(index)
        else:
            self._by_index[index] = summary
            self.periods[index] = float(m.period)

    def look_for_strangers(self) -> None:
        """Record every publisher of a graph topic that is not the graph's own node for it
        (:func:`rehab_runtime.trust.strangers`; a nameless endpoint counts once it has stayed so for
        ``UNNAMED_S``), every publisher beyond the graph's own that reaches the supervisor's own
        subscriptions (``intruders``), every publisher of an operator's topic the graph cannot hear for
        ``UNNAMED_S`` (``unheard``), and every node silent for ``SILENT_S`` (``silent``; not judged after a
        poll of its own that came late: this node was not served, and cannot tell)."""
        now = time.monotonic()
        self.names.poll(now)
        for topic in topics.PUBLISHERS:
            name = self.resolve_topic_name(topic)
            for who in trust.strangers(self, topic, self._unnamed, now, UNNAMED_S, mode=self.mode):
                names = self.foreign.setdefault(name, [])
                if who not in names:
                    names.append(who)
                    self.get_logger().warning(f"a publisher outside the graph on {name}: {who}")
        late = self._last_poll is not None and now - self._last_poll > max(1.0, 5 * self._poll_s)
        self._last_poll = now
        for name, since in list(self._since.items()):
            if name in self._ended:
                continue
            last = self._heard[name][0] if name in self._heard else since
            if late:        # this node itself was not served: it cannot tell who was silent
                self._since[name] = now
                if name in self._heard:
                    self._heard[name] = (now, self._heard[name][1])
            else:
                self._silence(name, now - last)
        for topic, (sub, allowed) in self._trusted.items():
            if extra := max(0, sub.get_publisher_count() - allowed):
                name = self.resolve_topic_name(topic)
                self.intruders[name] = max(extra, self.intruders.get(name, 0))
        for topic, sub in self._operators.items():
            name = self.resolve_topic_name(topic)
            listed = self.get_publishers_info_by_topic(name)
            if len(listed) <= sub.get_publisher_count():
                self._unheard_at.pop(topic, None)
            elif now - self._unheard_at.setdefault(topic, now) >= UNNAMED_S:    # not a match still under way
                names = self.unheard.setdefault(name, [])
                for info in listed:
                    who = trust.qualified(info.node_name, info.node_namespace)
                    if info.node_name != trust.UNKNOWN_NODE and who != self.get_fully_qualified_name() \
                            and who not in names:
                        names.append(who)
                        self.get_logger().warning(f"{who} publishes {name}, but the graph may not hear it (outside "
                                                  f"its partition: start it with the graph's Fast DDS profile)")

    def changed_between_trials(self) -> dict:
        """``{trial: {name: value}}``: the between-trial parameters the nodes took, at the trial they took
        effect (their ``parameter_changes`` counters), merged."""
        out: dict = {}
        for values in self.diagnostics.values():
            for trial, changed in (values.get("parameter_changes") or {}).items():
                if isinstance(changed, dict):
                    out.setdefault(str(trial), {}).update(changed)
        return dict(sorted(out.items(), key=lambda kv: int(kv[0])))

    def event_callback(self, m: TrialEvent):
        # first arrival of each kind (start/end of every trial, session_end), on the steady clock
        v = typed.event_dict(m)
        self.events.setdefault(v["kind"], (time.monotonic(), v))

    def _silence(self, name: str, gap: float) -> None:
        if gap > SILENT_S and gap > self.silent.get(name, 0.0):
            if name not in self.silent:
                self.get_logger().warning(f"{name} silent for {gap:.1f} s (no periodic diagnostics: its process "
                                          f"stalled or stopped)")
            self.silent[name] = round(gap, 2)

    def diagnostics_callback(self, arr: DiagnosticArray):
        # a node's final status (session complete, or its error) is the last it sends
        now = time.monotonic()
        stamp = msgs.ns_of(arr.header.stamp)
        for st in arr.status:
            values = msgs.status_values(st)
            self.diagnostics[st.name] = said = values | {"message": st.message, "level": level_of(st.level)}
            self.names.check_readers(values, now)
            if not self._periodic or st.name in self._ended:
                continue
            if "rate_hz" in values:          # a periodic one (real time, 1 Hz), stamped by its node's clock
                if st.name in self._heard:
                    self._silence(st.name, (stamp - self._heard[st.name][1]) / 1e9)
                self._heard[st.name] = (now, stamp)
            elif node_state(said) is not NodeState.REFUSED:  # its last: its end, its error or its stop (a refusal is not)
                self._ended.add(st.name)

    def recorder_callback(self, m: DiagnosticStatus):
        self.recorded = msgs.recorded_counts(m)
        self.recorder_reports += 1

    def e_stop(self, why: str) -> None:
        """Trigger the e-stop on the graph (every node latches it)."""
        self.get_logger().error(f"the session triggers the e-stop: {why}")
        self._e_stop.publish(Bool(data=True))

    def final(self, names) -> bool:
        """Every node in ``names`` (fully qualified) has sent its end-of-session diagnostics."""
        return all(self.state(n) is NodeState.COMPLETE for n in names)

    def state(self, name: str) -> NodeState:
        """What node ``name``'s last diagnostics say it is in (:func:`rehab_bringup.states.node_state`)."""
        return node_state(self.diagnostics.get(name))
