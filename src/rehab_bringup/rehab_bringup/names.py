"""Who else on the domain carries the graph's names (of the session's supervisor, :class:`GraphNames`):
other nodes named as a graph node (impostors, ghosts of exited processes, nodes no endpoint tells
apart), the graph's topics published under a namespace that is no robot of the session, clients of a
graph node's parameter and lifecycle services, and subscribers of the graph's topics that hear nothing
of it. Each is named (said once, in the session's result); ``--strict`` ends a session on most of them
(``watch.GraphWatch``)."""
from __future__ import annotations

import os
import time

from aan_core import params as P
from rehab_runtime import topics, trust

#: how long (steady s) an endpoint may stay without a node name before it counts as a stranger
UNNAMED_S = 2.0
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
#: the services of a graph node through which a client changes the experiment or a node's lifecycle
WATCHED_SERVICES = ("set_parameters", "set_parameters_atomically", "change_state")


class GraphNames:
    """The name checks of ``node`` (the session's supervisor, whose graph API they ask). ``robots``: every
    robot's namespace of the session (``node``'s own is one); ``own_pids``: a callable giving the pids of
    the session's own processes (they start after the supervisor); ``unnamed``: the supervisor's
    endpoint GID → when it was first seen without a node name (shared with its stranger check)."""

    def __init__(self, node, robots: tuple = (), own_pids=None, unnamed: dict | None = None):
        self.node = node
        self._own_pids = own_pids or (lambda: set())
        self._unnamed = {} if unnamed is None else unnamed
        ns = node.get_namespace()
        # a graph topic published under any namespace but these is a forgery's or another graph's
        self.robots = frozenset(robots) | {ns}
        #: the graph's node names in this namespace (the trial action's too)
        self.graph = frozenset(trust.qualified(n, ns) for n in (*P.ALL_CORE, "trial_action"))
        self.impostors: dict = {}
        self.ghosts: dict = {}
        self.unconfirmed: dict = {}
        self.other_namespaces: dict = {}
        self.service_clients: dict = {}
        self.unheard_subscribers: dict = {}
        self._ghost_since: dict = {}      # graph node name → steady s a ghost of it was first seen
        self._twice_since: dict = {}      # graph node name → steady s since which two live nodes carry it
        self._sub_seen: dict = {}         # subscription GID → steady s the graph API first listed it

    def poll(self, now: float) -> None:
        """One of the supervisor's polls: every check but the readers' (judged as reports arrive)."""
        self.look_for_impostors()
        self.look_for_other_namespaces()
        self.look_for_service_clients()
        for topic in topics.PUBLISHERS:      # when each subscriber was first listed, report or not
            self._first_seen(self.node.get_subscriptions_info_by_topic(self.node.resolve_topic_name(topic)), now)

    def look_for_names(self) -> None:
        """Graph topics under other namespaces and clients of the graph's services, once more (at the end:
        a short session may end between two polls)."""
        self.look_for_other_namespaces()
        self.look_for_service_clients()

    def confirm_impostors(self) -> dict:
        """At the session's end: every other node still carrying a graph node's name counts once it has
        been there ``SEEN_BEFORE_S`` (:meth:`look_for_impostors`); returns ``impostors``."""
        self.look_for_impostors(final=True)
        return self.impostors

    # -- nodes named as the graph's -------------------------------------------------------------------
    def look_for_impostors(self, final: bool = False) -> None:
        """``impostors``: ``{graph node name: how many other live nodes carry it}`` on the domain, inside the
        partition or not. A parameter set or a service call to that name may reach either (one answered
        "failed" while the graph's applied it): said once, named in the result, fatal under --strict. One
        counts once it has stayed ``IMPOSTOR_S`` (a process of a session just ended on this domain is still
        going down), or at the end (``final``) once it has been there ``SEEN_BEFORE_S``. ``ghosts``: the
        same for nodes of processes of this host that have exited (discovery keeps a SIGKILLed process's
        participant until its lease ends): said, not counted, until one has lingered ``GHOST_S`` (longer
        than any lease here: then it is no ghost). ``unconfirmed``: nodes no endpoint tells apart."""
        graph = self.graph | {self.node.get_fully_qualified_name()}
        seen: dict = {}
        for name, space in self.node.get_node_names_and_namespaces():
            fq = trust.qualified(name, space)
            if fq in graph:
                seen[fq] = seen.get(fq, 0) + 1
        now = time.monotonic()
        for fq in graph:
            live, ghosts, unknown = self._lives(fq) if seen.get(fq, 0) > 1 else (seen.get(fq, 0), 0, 0)
            if unknown > self.unconfirmed.get(fq, 0):
                self._warn(f"{unknown} more node(s) named {fq} that no endpoint tells apart from the graph's "
                           f"(without /rosout, or not yet discovered): named, not counted")
                self.unconfirmed[fq] = unknown
            if not ghosts:
                self._ghost_since.pop(fq, None)
            elif now - self._ghost_since.setdefault(fq, now) > GHOST_S:
                live, ghosts = live + ghosts, 0       # lingering past any lease: not a ghost
            if ghosts > self.ghosts.get(fq, 0):
                self._warn(f"{ghosts} node(s) named {fq} of a process that has exited linger on the domain (a "
                           f"killed process's participant, until its lease ends)")
                self.ghosts[fq] = ghosts
            if live < 2:
                self._twice_since.pop(fq, None)
                continue
            if now - self._twice_since.setdefault(fq, now) < (SEEN_BEFORE_S if final else IMPOSTOR_S):
                continue
            if live - 1 > self.impostors.get(fq, 0):
                if fq not in self.impostors:
                    self._warn(f"{live - 1} other node(s) on the domain named {fq} ({trust.others_named(self.node, fq, self._own_pids())}): "
                               f"a parameter set or a service call to that name may reach either")
                self.impostors[fq] = live - 1

    def _lives(self, fq: str) -> tuple:
        """``(live, ghosts, unknown)`` of the nodes named ``fq``: with the graph's own pids known
        (``own_pids``), live are its own node (however often the graph cache lists it: a node of a process
        going down is listed twice for a moment) and the other processes' nodes, and a node no endpoint
        tells apart is ``unknown``; without them every node not a ghost is live."""
        own = self._own_pids()
        k = trust.nodes_by_life(self.node, fq, own)
        if not own:
            return k["ours"] + k["others"] + k["unknown"], k["ghosts"], 0
        return min(1, k["ours"]) + k["others"], k["ghosts"], k["unknown"]

    # -- topics and services --------------------------------------------------------------------------
    def look_for_other_namespaces(self) -> None:
        """``other_namespaces``: ``{topic: its publishers}`` of the graph's topics published under a
        namespace that is no robot of this session (``/ghost/trial_summary``): a bag or a view would read
        them as a robot's (``bag info`` marks such a namespace as no session's). Said once per publisher,
        named in the result (a publisher without a node name once it has stayed so ``UNNAMED_S``), fatal
        under --strict."""
        names = sorted(topics.GRAPH_NAMES, key=len, reverse=True)
        for topic, _ in self.node.get_topic_names_and_types():
            ns = next((topic[:-len(n) - 1] or "/" for n in names if topic.endswith("/" + n)), None)
            if ns is None or ns in self.robots:
                continue
            publishers = self.node.get_publishers_info_by_topic(topic)
            who = self.other_namespaces.setdefault(topic, [])
            now = time.monotonic()
            for info in publishers:
                if info.node_name == trust.UNKNOWN_NODE:      # its node's name may come: as strangers() waits
                    if now - self._unnamed.setdefault(bytes(info.endpoint_gid).hex(), now) < UNNAMED_S:
                        continue
                    name = "(no ROS node)"
                else:
                    name = trust.qualified(info.node_name, info.node_namespace)
                if name not in who:
                    who.append(name)
                    self._warn(f"{name} publishes {topic}: a graph topic under {ns}, which is no robot of this "
                               f"session (a bag or a view would read it as a robot's)")
            if not who and not publishers:
                del self.other_namespaces[topic]     # no publisher (a subscriber's topic): nothing forged

    def look_for_service_clients(self) -> None:
        """``service_clients``: ``{service: [nodes]}`` of the nodes other than the supervisor (the session's:
        its lifecycle manager's clients are there; a stranger taking its name is an impostor) with a client
        of a graph node's ``set_parameters``, ``set_parameters_atomically`` or ``change_state`` (the graph
        API lists clients by node): who can change the experiment or a node's lifecycle. A therapist's
        between-trial set is one (``ros2 param set``: docs/parameters.md); said once per client, fatal
        under --strict."""
        watched = {f"{fq}/{srv}" for fq in self.graph for srv in WATCHED_SERVICES}
        me = self.node.get_fully_qualified_name()
        for name, space in self.node.get_node_names_and_namespaces():
            who = trust.qualified(name, space)
            if who == me:
                continue
            try:
                clients = self.node.get_client_names_and_types_by_node(name, space)
            except Exception:            # the node left between the two queries  # noqa: BLE001
                continue
            for service, _ in clients:
                if service in watched and who not in self.service_clients.get(service, []):
                    self.service_clients.setdefault(service, []).append(who)
                    self._warn(f"{who} has a client of {service}: it can change the experiment or a node's "
                               f"lifecycle")

    # -- subscribers that hear nothing ----------------------------------------------------------------
    def check_readers(self, values: dict, now: float) -> None:
        """``unheard_subscribers``: ``{topic: [nodes]}`` of the subscribers of a graph topic that hear
        nothing the graph publishes (outside its partition, or an incompatible QoS). Judged as a node's
        report arrives (``values``: its ``readers/<topic>``, the readers its publisher is matched to),
        against the graph API's subscribers of the topic then, those listed since ``MATCHED_S`` before:
        more than matched, and the nodes beyond the session's own among them are named (with the line
        that fixes it), once."""
        ours = self.graph | {self.node.get_fully_qualified_name()}
        for key, matched in values.items():
            if not key.startswith("readers/") or not isinstance(matched, int):
                continue
            topic = key[len("readers/"):]
            listed = self.node.get_subscriptions_info_by_topic(topic)
            self._first_seen(listed, now)
            old = [i for i in listed if self._sub_seen[bytes(i.endpoint_gid).hex()] <= now - MATCHED_S]
            if len(old) <= matched:
                continue
            for info in old:
                who = trust.qualified(info.node_name, info.node_namespace)
                if info.node_name == trust.UNKNOWN_NODE or who in ours or who in self.unheard_subscribers.get(topic, []):
                    continue
                self.unheard_subscribers.setdefault(topic, []).append(who)
                profile = os.environ.get(PROFILE_ENV) or "the graph's profile"
                self._warn(f"{who} subscribes to {topic} but may hear nothing the graph publishes (outside its "
                           f"partition, or an incompatible QoS): start it with {PROFILE_ENV}={profile}")

    def _first_seen(self, infos, now: float) -> None:
        for info in infos:
            self._sub_seen.setdefault(bytes(info.endpoint_gid).hex(), now)

    def _warn(self, text: str) -> None:
        self.node.get_logger().warning(text)
