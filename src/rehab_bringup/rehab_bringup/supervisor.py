"""The session's own node: it hears the trial summaries and events, every node's final
diagnostics and the recorder's progress, and tells the session when the graph is done."""
from __future__ import annotations

import os
import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rehab_interfaces.msg import TrialCommand, TrialEvent, TrialSummary
from std_msgs.msg import Bool, Empty

from aan_core import params as P
from rehab_runtime import msgs, topics, trust, typed

from .states import NodeState, node_state

#: how long (steady s) an endpoint may stay without a node name before it counts as a stranger
UNNAMED_S = 2.0
#: real time: how long (steady s) a node's 1 Hz diagnostics may pause before it counts as silent (a
#: stalled or stopped process)
SILENT_S = 2.5
#: how long (steady s) a node of an exited process may linger before it counts as live: longer than the
#: participant lease Fast DDS gives by default (20 s), after which discovery drops a participant that is gone
GHOST_S = 30.0
#: how long (steady s) a second live node may carry a graph node's name before it counts (before the end)
IMPOSTOR_S = 3.0
#: at the end, how long one must have been there (a graph cache lists a node of a process going down
#: twice for a moment: seen once, at the very end, in a CI run)
SEEN_BEFORE_S = 1.0
#: how long (steady s) a subscriber must have been listed before a publisher's matched readers tell on it
#: (matching follows discovery within milliseconds here; a lockstep session can end 2 s after it starts)
MATCHED_S = 0.5
#: the environment variable of the Fast DDS profile that puts a process in the graph's partition
PROFILE_ENV = "FASTRTPS_DEFAULT_PROFILES_FILE"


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
        # the pids of the session's own processes (a callable: processes start after this node)
        self._own_pids = own_pids or (lambda: set())
        self.unconfirmed: dict = {}
        # the session's robots' namespaces: a graph topic published under any other is a forgery's or another graph's
        self.robots = frozenset(robots) | {self.get_namespace()}
        self.other_namespaces: dict = {}
        self.service_clients: dict = {}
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
        self.unheard_subscribers: dict = {}
        self._sub_seen: dict = {}          # subscription GID → steady s the graph API first listed it
        self.impostors: dict = {}
        self.ghosts: dict = {}
        self._ghost_since: dict = {}      # graph node name → steady s a ghost of it was first seen
        self._twice_since: dict = {}      # graph node name → steady s since which two live nodes carry it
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
        self._look_for_impostors()
        self._look_for_other_namespaces()
        self._look_for_service_clients()
        self._list_subscribers(now)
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

    def _look_for_impostors(self, final: bool = False) -> None:
        """``impostors``: ``{graph node name: how many other live nodes carry it}`` on the domain, inside the
        partition or not, with endpoints or without. A parameter set or a service call to that name may
        reach either (one answered "failed" while the graph's applied it): said once, named in the
        result, and the session fails on it. One counts once it has stayed ``IMPOSTOR_S`` (a process of a
        session just ended on this domain is still going down), or is still there at the end (``final``).
        ``ghosts``: the same for nodes of processes of this host that have exited (discovery keeps a
        SIGKILLed process's participant until its lease ends): said, not fatal, until one has lingered
        ``GHOST_S`` (longer than any lease here: then it is no ghost)."""
        ns = self.get_namespace()
        graph = {trust.qualified(n, ns) for n in (*P.ALL_CORE, "trial_action")} | {self.get_fully_qualified_name()}
        seen: dict = {}
        for name, space in self.get_node_names_and_namespaces():
            fq = trust.qualified(name, space)
            if fq in graph:
                seen[fq] = seen.get(fq, 0) + 1
        now = time.monotonic()
        for fq in graph:
            live, ghosts, unknown = self._lives(fq) if seen.get(fq, 0) > 1 else (seen.get(fq, 0), 0, 0)
            if unknown > self.unconfirmed.get(fq, 0):
                self.get_logger().warning(f"{unknown} more node(s) named {fq} that no endpoint tells apart from the "
                                          f"graph's (without /rosout, or not yet discovered): named, not counted")
                self.unconfirmed[fq] = unknown
            if not ghosts:
                self._ghost_since.pop(fq, None)
            elif now - self._ghost_since.setdefault(fq, now) > GHOST_S:
                live, ghosts = live + ghosts, 0       # lingering past any lease: not a ghost
            if ghosts > self.ghosts.get(fq, 0):
                self.get_logger().warning(f"{ghosts} node(s) named {fq} of a process that has exited linger on "
                                          f"the domain (a killed process's participant, until its lease ends)")
                self.ghosts[fq] = ghosts
            if live < 2:
                self._twice_since.pop(fq, None)
                continue
            if now - self._twice_since.setdefault(fq, now) < (SEEN_BEFORE_S if final else IMPOSTOR_S):
                continue
            if live - 1 > self.impostors.get(fq, 0):
                if fq not in self.impostors:
                    self.get_logger().warning(f"{live - 1} other node(s) on the domain named {fq}: a parameter set "
                                              f"or a service call to that name may reach either")
                self.impostors[fq] = live - 1

    def _look_for_other_namespaces(self) -> None:
        """``other_namespaces``: ``{topic: its publishers}`` of the graph's topics published under a
        namespace that is no robot of this session (``/ghost/trial_summary``): a bag or a view would read
        them as a robot's (``bag info`` marks such a namespace as no session's). Said once per publisher,
        named in the result, fatal under --strict."""
        names = sorted(topics.GRAPH_NAMES, key=len, reverse=True)
        for topic, _ in self.get_topic_names_and_types():
            ns = next((topic[:-len(n) - 1] or "/" for n in names if topic.endswith("/" + n)), None)
            if ns is None or ns in self.robots:
                continue
            who = self.other_namespaces.setdefault(topic, [])
            now = time.monotonic()
            for info in self.get_publishers_info_by_topic(topic):
                if info.node_name == trust.UNKNOWN_NODE:      # its node's name may come: as strangers() waits
                    if now - self._unnamed.setdefault(bytes(info.endpoint_gid).hex(), now) < UNNAMED_S:
                        continue
                    name = "(no ROS node)"
                else:
                    name = trust.qualified(info.node_name, info.node_namespace)
                if name not in who:
                    who.append(name)
                    self.get_logger().warning(f"{name} publishes {topic}: a graph topic under {ns}, which is no robot "
                                              f"of this session (a bag or a view would read it as a robot's)")
            if not who and not self.get_publishers_info_by_topic(topic):
                del self.other_namespaces[topic]     # no publisher (a subscriber's topic): nothing forged

    def _look_for_service_clients(self) -> None:
        """``service_clients``: ``{service: [nodes]}`` of the nodes other than this one (the session's:
        its lifecycle manager's clients are here; a stranger taking its name is an impostor) with a client
        of a graph node's ``set_parameters``,
        ``set_parameters_atomically`` or ``change_state`` (the graph API lists clients by node): who can
        change the experiment or a node's lifecycle. A therapist's between-trial set is one (``ros2 param
        set``: docs/parameters.md); said once per client, fatal under --strict."""
        ns = self.get_namespace()
        watched = {f"{trust.qualified(n, ns)}/{srv}" for n in (*P.ALL_CORE, "trial_action")
                   for srv in ("set_parameters", "set_parameters_atomically", "change_state")}
        me = self.get_fully_qualified_name()
        for name, space in self.get_node_names_and_namespaces():
            who = trust.qualified(name, space)
            if who == me:
                continue
            try:
                clients = self.get_client_names_and_types_by_node(name, space)
            except Exception:            # the node left between the two queries  # noqa: BLE001
                continue
            for service, _ in clients:
                if service in watched and who not in self.service_clients.get(service, []):
                    self.service_clients.setdefault(service, []).append(who)
                    self.get_logger().warning(f"{who} has a client of {service}: it can change the experiment "
                                              f"or a node's lifecycle")

    def changed_between_trials(self) -> dict:
        """``{trial: {name: value}}``: the between-trial parameters the nodes took, at the trial they took
        effect (their ``parameter_changes`` counters), merged."""
        out: dict = {}
        for values in self.diagnostics.values():
            for trial, changed in (values.get("parameter_changes") or {}).items():
                if isinstance(changed, dict):
                    out.setdefault(str(trial), {}).update(changed)
        return dict(sorted(out.items(), key=lambda kv: int(kv[0])))

    def _list_subscribers(self, now: float) -> None:
        """When each subscriber of a graph topic was first listed by the graph API (steady s)."""
        for topic in topics.PUBLISHERS:
            for info in self.get_subscriptions_info_by_topic(self.resolve_topic_name(topic)):
                self._sub_seen.setdefault(bytes(info.endpoint_gid).hex(), now)

    def _check_readers(self, values: dict, now: float) -> None:
        """``unheard_subscribers``: ``{topic: [nodes]}`` of the subscribers of a graph topic that hear
        nothing the graph publishes (outside its partition, or an incompatible QoS). Judged as a node's
        report arrives (its ``readers/<topic>``: the readers its publisher is matched to), against the graph
        API's subscribers of the topic then, those listed since ``MATCHED_S`` before: more than matched,
        and the nodes beyond the session's own among them are named (with the line that fixes it), once."""
        ns = self.get_namespace()
        ours = {trust.qualified(n, ns) for n in (*P.ALL_CORE, "trial_action")} | {self.get_fully_qualified_name()}
        self._list_subscribers(now)
        for key, matched in values.items():
            if not key.startswith("readers/") or not isinstance(matched, int):
                continue
            topic = key[len("readers/"):]
            old = [i for i in self.get_subscriptions_info_by_topic(topic)
                   if self._sub_seen.get(bytes(i.endpoint_gid).hex(), now) <= now - MATCHED_S]
            if len(old) <= matched:
                continue
            for info in old:
                who = trust.qualified(info.node_name, info.node_namespace)
                named = self.unheard_subscribers.get(topic, [])
                if info.node_name == trust.UNKNOWN_NODE or who in ours or who in named:
                    continue
                self.unheard_subscribers.setdefault(topic, []).append(who)
                profile = os.environ.get(PROFILE_ENV) or "the graph's profile"
                self.get_logger().warning(f"{who} subscribes to {topic} but may hear nothing the graph publishes "
                                          f"(outside its partition, or an incompatible QoS): start it with "
                                          f"{PROFILE_ENV}={profile}")

    def _lives(self, fq: str) -> tuple:
        """``(live, ghosts, unknown)`` of the nodes named ``fq``: with the graph's own pids known
        (``own_pids``), live are its own node (however often the graph cache lists it: a node of a process
        going down is listed twice for a moment) and the other processes' nodes, and a node no endpoint
        tells apart is ``unknown``; without them every node not a ghost is live."""
        own = self._own_pids()
        k = trust.nodes_by_life(self, fq, own)
        if not own:
            return k["ours"] + k["others"] + k["unknown"], k["ghosts"], 0
        return min(1, k["ours"]) + k["others"], k["ghosts"], k["unknown"]

    def look_for_names(self) -> None:
        """Graph topics under other namespaces and clients of the graph's services, once more (at the end:
        a short session may end between two polls)."""
        self._look_for_other_namespaces()
        self._look_for_service_clients()

    def confirm_impostors(self) -> dict:
        """At the session's end: every other node still carrying a graph node's name counts once it has
        been there ``SEEN_BEFORE_S`` (:meth:`_look_for_impostors`); returns ``impostors``."""
        self._look_for_impostors(final=True)
        return self.impostors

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
            self._check_readers(values, now)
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
