"""Base classes of the graph's nodes: managed (lifecycle) nodes with parameters from the schema, the
tick grid, rejection counting, a steady-clock watchdog on missing inputs, diagnostics, the e-stop,
and the end-of-session flag.

The lifecycle (``rclpy.lifecycle``, the ``lifecycle_msgs`` services ``~/change_state`` and
``~/get_state``): constructed, a node has declared its parameters and hears the e-stop (unconfigured);
**configure** checks them (the scenario's cross-checks, the node's own), builds the core's objects
and creates its publishers and subscriptions (a refusal names the parameter, in the log and on
``/diagnostics``, and leaves the node unconfigured); **activate** makes its inputs count and its
outputs flow; **deactivate** is a node's protective stop (the plant and the controller hold the
robot), then silence; **cleanup** destroys what configure made; **shutdown** ends the node's process.
Inputs that arrive while a node is not active are ignored and counted (``ignored``). With
``graph.autostart`` (the default) a node configures and activates itself as it is built.

One class per mode: a node's class derives from :class:`LockstepNode` or :class:`RealtimeNode`
(both :class:`GraphNode`), and :class:`ByMode` builds the one of its ``graph.mode``.

A graph node is made of parts, each in a module of its own and tested alone: the managed-node base
(:mod:`.managed_node`: lifecycle, what configure made, refusals), counted publishers
(:mod:`.publish_counter`), the input gate (:mod:`.input_gate`: active-only inputs, checks, rejections),
the trust monitor (:mod:`.trust_monitor`), the watchdog (:mod:`.watchdog`) and the diagnostics
(:mod:`.diagnostics`: one-off and periodic reports, the ``state`` key). rclpy's internals are touched
in :mod:`.rclpy_compat` only. The runner asks a node to stop with :meth:`GraphNode.request_stop`.

Lockstep needs wall-clock watchdogs (simulated time stands still while an input is missing), so
the watchdog runs on a STEADY_TIME clock; control logic itself runs on the ticks' stamps (sim time).
"""
from __future__ import annotations

import gc

from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.parameter import Parameter
from rehab_interfaces.msg import SafetyEvent
from std_msgs.msg import Bool, Empty

from aan_core import params as P

from . import msgs, rosparams, runner, topics, trust, typed
from .diagnostics import PERIOD_S as DIAGNOSTICS_PERIOD_S
from .diagnostics import REFUSED, SESSION_COMPLETE, STOPPED_EARLY, Diagnostics, State
from .input_gate import InputGate
from .managed_node import ManagedNode
from .trust_monitor import INTRUDER, TrustMonitor
from .watchdog import Watchdog

__all__ = ["GraphNode", "LockstepNode", "RealtimeNode", "ByMode", "mode_of", "SESSION_COMPLETE", "STOPPED_EARLY",
           "REFUSED", "INTRUDER", "DIAGNOSTICS_PERIOD_S"]


class NodeInputs:
    """A graph node's inputs (a part of :class:`GraphNode`): subscriptions through its
    :class:`~rehab_runtime.input_gate.InputGate` (``gate``), trust in who publishes them
    (:class:`~rehab_runtime.trust_monitor.TrustMonitor`, ``trust``), the steady-clock
    :class:`~rehab_runtime.watchdog.Watchdog` on missing inputs, and how its session ends
    (``finish``, ``fail``)."""

    def subscribe(self, msg_type, topic: str, callback, qos=None):
        """``create_subscription`` (QoS default :meth:`input_qos`), acting only while the node is
        active (what comes otherwise is ignored and counted), that names a publisher whose QoS
        is incompatible at once (rclpy's incompatible-QoS event): topic, policy, who offers what.
        Such a publisher's messages never arrive; the watchdog's later message names it again."""
        qos = self.input_qos() if qos is None else qos
        sub = self.create_subscription(msg_type, topic, self.gate.gated(topic, callback, self), qos,
                                       event_callbacks=self.trust.events(topic, qos))
        self.trust.watch(topic, sub)
        return sub

    def _matched_more(self) -> None:
        if self.active and not (self.done or self.error) and (why := self.intrusion()):
            self.fail(why)

    @property
    def rejected(self) -> dict:
        """Inputs rejected since configure, by topic."""
        return self.gate.rejected

    @property
    def ignored(self) -> dict:
        """Inputs heard while not active, by topic."""
        return self.gate.ignored

    @property
    def incompatible(self) -> dict:
        """Topic → the last QoS policy a publisher was refused on."""
        return self.trust.incompatible

    @property
    def intruded(self) -> dict:
        """Graph topic → most publishers matched beyond the graph's own."""
        return self.trust.intruded

    def intrusion(self) -> str | None:
        """Why this node cannot trust its inputs, or None (:meth:`TrustMonitor.intrusion`)."""
        return self.trust.intrusion()

    def joint_vectors(self, topic: str, msg, *fields):
        """``(x1, x2)`` of each of ``msg``'s ``fields`` in ``joint_names`` order, as a tuple; or None,
        the message rejected and counted (:func:`msgs.joint_vector` says why)."""
        return self.gate.joint_vectors(self.names, topic, msg, *fields)

    def reject(self, topic: str, reason: str) -> None:
        """Count and log a rejected input message (throttled); it is not used."""
        self.gate.reject(topic, reason)

    def input_tick(self, topic: str, msg) -> int | None:
        """The tick of input ``msg``'s stamp, or None (rejected and counted) if it is off the dt grid
        or outside the session's ticks."""
        return self.gate.tick(self.ticks, self.total_ticks, topic, msg)

    def stamp(self, n: int):
        """The stamp (``builtin_interfaces/Time``) of tick ``n``."""
        return msgs.stamp_of(self.ticks.ns(n))

    def progressed(self) -> None:
        self.watchdog.progressed()

    def waiting_for(self) -> list[str]:
        """Topics whose message for the current tick has not arrived (empty: not waiting)."""
        return []

    def _watch(self) -> None:
        if self.done or self.error:
            return
        if why := self.intrusion():
            self.fail(why)
            return
        missing = self.waiting_for()
        idle = self.watchdog.overdue(bool(missing))
        if idle is not None:
            parts = []
            for t in missing:
                if t not in topics.GRAPH_TOPICS:        # not a topic: what the node waits for, in words
                    parts.append(t)
                    continue
                who = trust.publishers_of(self, t)
                extra = f", {self.rejected[t]} rejected" if self.rejected.get(t) else ""
                if t in self.incompatible:
                    extra += f", a publisher with incompatible QoS ({self.incompatible[t]})"
                parts.append(f"{self.resolve_topic_name(t)} (from {who}{extra})")
            self.fail(f"no input for {idle:.1f} s: waiting for " + "; ".join(parts))

    def fail(self, reason: str) -> None:
        """The node's session failed: it deactivates (its protective stop is its last command, then
        silence: its counters are final) and says why in its last diagnostics."""
        self.error = reason
        self.get_logger().error(reason)
        if self.active:
            self.trigger_deactivate()
        self.publish_diagnostics(DiagnosticStatus.ERROR, reason, state=State.FAILED)

    def finish(self) -> None:
        if why := self.intrusion():            # one that joined since the last watch
            self.fail(why)
            return
        self.done = True
        self.get_logger().info(SESSION_COMPLETE)
        self.publish_diagnostics(DiagnosticStatus.OK, SESSION_COMPLETE, state=State.COMPLETE)


class NodeSafety:
    """A graph node's part in the graph's safety (of :class:`GraphNode`): the e-stop every node
    latches, ``safety_reset``, ``safety_event``, and a stop asked by a signal."""

    def safety_event(self, kind: str, **fields) -> None:
        """One ``SafetyEvent`` of ``kind`` now (reliable, transient local: the bag and a late reader have
        it); ``fields``: :func:`rehab_runtime.typed.safety_msg`'s."""
        self._safety_pub.publish(typed.safety_msg(kind, self.get_fully_qualified_name(),
                                                  self.get_clock().now().nanoseconds, **fields))

    def _on_e_stop(self, msg: Bool) -> None:
        self.e_stop_messages += 1
        if not msg.data or self.e_stopped:          # false is a button's idle state: only reset releases
            return
        self.e_stopped = True
        self.e_stops += 1
        self.get_logger().error("e-stop: latched until safety_reset")
        if self.configured:
            self.on_e_stop()

    def _on_safety_reset(self, msg: Empty) -> None:
        was = self.e_stopped
        self.e_stopped = False
        if (self.configured and self.on_safety_reset()) or was:
            self.get_logger().warning("safety reset: e-stop and protective stop released")

    def on_e_stop(self) -> None:
        """A node's reaction to the e-stop (the plant and the controller engage their protective stop)."""

    def on_safety_reset(self) -> bool:
        """A node's release of its protective stop on ``safety_reset``; whether it had one engaged."""
        return False

    def request_stop(self, cause: str) -> None:
        """Asked to stop by ``cause`` (the runner's: a signal's name, SIGINT/SIGTERM) before the end of
        its session: it deactivates (the plant's and the controller's protective stop, then silence:
        what is left is to see its last messages acknowledged) and says so in its last diagnostics
        (the session names the node); one that had failed repeats its error there, with its counters
        now final. Its periodic diagnostics end here."""
        self.stop_requested_by = cause
        if self.done:
            return
        if self.active:
            self.trigger_deactivate()
        if self.error:          # it failed and went on holding the robot: its counters, now final
            self.publish_diagnostics(DiagnosticStatus.ERROR, self.error)
            return
        why = f"stopped by {cause or 'a signal'} {STOPPED_EARLY}"
        self.get_logger().warning(why)
        self.publish_diagnostics(DiagnosticStatus.WARN, why, state=State.STOPPED_EARLY)

    def stop_cause(self) -> str:
        """Why the node is deactivating, in words: a stop asked (:meth:`request_stop`), or the lifecycle's."""
        return f"stopped by {self.stop_requested_by}" if self.stop_requested_by else "deactivated (lifecycle)"


class NodeReports:
    """What a graph node reports (of :class:`GraphNode`): its counters, its last diagnostics, and
    whether what it sent is acknowledged (``settled``)."""

    #: topics this node publishes that the session's observers (graph.observers) must subscribe to
    observed_topics: tuple = (topics.DIAGNOSTICS,)

    def unsettled(self) -> list[str]:
        """What :meth:`settled` still waits for: observers not yet matched (DDS matches, not the
        graph cache, which can count a reader before the writer has matched it), messages not yet
        acknowledged."""
        need = self.values["graph.observers"]
        observed = {self.resolve_topic_name(t) for t in self.observed_topics}
        out = [f"{p.topic_name}: {p.get_subscription_count()}/{need} observers matched" for p in self.publishers
               if p.topic_name in observed and p.get_subscription_count() < need]
        return out + [f"{t}: unacknowledged" for t in runner.unacknowledged(self)]

    def settled(self) -> bool:
        """Done, and every message it sent is acknowledged by its readers, the observers among them.

        A reliable writer destroyed right after ``publish`` can take the message with it; and a late
        observer gets the transient-local history only while the writer lives: hence the linger.
        """
        return bool(self.done or self.error) and not self.unsettled()

    def counters(self) -> dict:
        """What the node counted (deterministic in lockstep: it also goes into the bag's trial_event)."""
        return {"rejected": dict(self.rejected)} | (
            {"incompatible_qos": dict(self.incompatible)} if self.incompatible else {}) | (
            {"e_stop": self.e_stopped, "e_stops": self.e_stops} if self.e_stops else {}) | (
            {"parameter_changes": {str(k): v for k, v in self.parameter_changes.items()}}
            if self.parameter_changes else {}) | ({"ignored_inactive": dict(self.ignored)} if self.ignored else {}) | (
            {"intruders": dict(self.intruded)} if self.intruded else {})

    def wall_stats(self) -> dict:
        """Wall-clock figures, reported in diagnostics only."""
        return {}

    def hardware_id(self) -> str:
        """The robot this node serves: its namespace and the joints it controls."""
        return f"{self.get_namespace().rstrip('/')}/{'+'.join(self.names)}"

    def readers(self) -> dict:
        """``{"readers/<topic>": n}``: the readers each of its publishers is matched to now (DDS matches:
        inside the graph's partition, with a compatible QoS), for the session to tell apart the subscribers
        the graph API lists that hear nothing. In diagnostics only: not deterministic."""
        counted = self.publish_counter.counts
        return {f"readers/{p.topic_name}": p.get_subscription_count() for p in self.publishers
                if p.topic_name in counted}

    def publish_diagnostics(self, level=DiagnosticStatus.OK, message: str = "", state: str = State.RUNNING,
                            refused: str | None = None) -> None:
        """Counters (rejected inputs, messages sent, this one included), the readers of its publishers and
        the node's ``state`` (``refused``: the transition refused) as a DiagnosticArray."""
        own = (self.counters() | self.wall_stats() | self.readers()) if self.configured else NodeReports.counters(self)
        self.diagnostics.report(level, message, own, state, refused)


class GraphNode(NodeInputs, NodeSafety, NodeReports, ManagedNode):
    """A node of the AAN graph, either mode's: :class:`LockstepNode` or :class:`RealtimeNode` is the base
    of a node class. Subclasses call ``super().__init__(name, **kwargs)`` and nothing more: what they
    build goes in :meth:`configure` (run by the lifecycle's configure transition, at once with
    ``graph.autostart``); :meth:`deactivate` sends their last messages. A node's ``graph.mode`` must be
    its class's :attr:`mode` (:class:`ByMode` picks the class): configure refuses another.

    Its parts: the managed-node base (:class:`~rehab_runtime.managed_node.ManagedNode`: lifecycle,
    counted publishers), ``gate`` (:class:`InputGate`), ``trust`` (:class:`TrustMonitor`), ``watchdog``
    (:class:`Watchdog`, made by configure), ``diagnostics`` (:class:`Diagnostics`)."""

    #: the ``graph.mode`` this class runs (its mode base's)
    mode: str | None = None

    #: how much longer than ``watchdog.input_timeout`` this node waits before it gives up (the plant,
    #: which knows what is missing, reports first)
    timeout_factor = 2.0

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        self._specs = rosparams.node_specs(name)
        # a value outside its range (a parameter file's) is refused here, naming the key
        self.values = rosparams.declare(self, self._specs)
        self.linger_s = self.values["graph.linger"]
        self.error: str | None = None
        self.done = False
        self.stop_requested_by: str | None = None      # the cause of request_stop, once asked
        self.gate = InputGate(lambda text: self.get_logger().warning(text, throttle_duration_sec=1.0))
        self.trust = TrustMonitor(self, self._matched_more)
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.diagnostics = Diagnostics(self)
        # the e-stop, in every state: any node or operator may trigger it, every node latches and reports it
        self.e_stopped = False
        self.e_stops = 0
        self.e_stop_messages = 0           # every message heard on e_stop, true or false
        self._safety_pub = self.create_publisher(SafetyEvent, topics.SAFETY_EVENT, topics.GRAPH_QOS)
        self.create_subscription(Bool, topics.E_STOP, self._on_e_stop, topics.COMMAND_QOS)
        self.create_subscription(Empty, topics.SAFETY_RESET, self._on_safety_reset, topics.COMMAND_QOS)
        # a therapist's parameters (params.BETWEEN_TRIALS) this node declares: queued when set, taken at
        # the next trial's start (take_pending), recorded by trial index
        self.pending: dict = {}
        self.parameter_changes: dict = {}
        self.add_post_set_parameters_callback(self._queue_between_trials)
        self.add_on_set_parameters_callback(lambda prms: self.check_set(prms) if self.configured
                                            else SetParametersResult(successful=True))
        self._carried: str | None = None   # a protective stop latched before a cleanup: engaged again at configure
        if self.values["graph.autostart"]:
            self.autostart()

    def report_refusal(self, transition: str) -> None:
        """On /diagnostics: ERROR, the refusal's text, state REFUSED naming the transition."""
        self.publish_diagnostics(DiagnosticStatus.ERROR, self.refusal, state=State.REFUSED, refused=transition)

    def _build(self) -> None:
        rosparams.refuse_unknown(self)
        self.values = rosparams.values(self, self._specs)   # set since construction: now in force
        self.pending = {}
        self._check_mode()
        self._configure_graph()
        self.configure()

    def _built(self) -> None:
        if self.e_stopped:                  # latched before: the node starts held
            self.on_e_stop()
        if self._carried:                   # a stop latched before a cleanup is not released by it
            self.engage_stop(f"{self._carried} (latched before a cleanup)")
            self._carried = None
        self._configured()

    def _check_mode(self) -> None:
        """ValueError if this node's ``graph.mode`` is not its class's (one line: which class runs it)."""
        given = self.values["graph.mode"]
        if given != self.mode:
            raise ValueError(f"parameter 'graph.mode' is {given!r}, but {type(self).__name__} runs "
                             f"{self.mode!r}: build the node with its mode's class ({__name__}.ByMode)")

    def _configure_graph(self) -> None:
        sc = self.scenario = rosparams.scenario_of(self, self.values)
        self.names = tuple(self.values["joint_names"])
        self.ticks = sc.ticks                  # stamp ↔ tick ↔ (trial, phase)
        self.N, self.total_ticks = self.ticks.N, self.ticks.total
        self.gate.rejected = {}
        self.trust.reset()
        self.watchdog = Watchdog(self.values["watchdog.input_timeout"] * self.timeout_factor,
                                 lambda: self.steady.now().nanoseconds)
        self.create_timer(self.watchdog.period_s, self._watch, clock=self.steady)
        self._configure_mode()

    def _configure_mode(self) -> None:
        """A mode's part of configure, before the node's own :meth:`configure`."""

    def _configured(self) -> None:
        """A mode's part once configure succeeded."""

    def configure(self) -> None:
        """A node's own configure: its core objects, publishers, subscriptions and timers (publishers
        made here are lifecycle publishers, timers and ``subscribe``'s inputs act only while active).
        ValueError (naming the parameter) refuses the transition."""

    def check_set(self, params) -> SetParametersResult:
        """A configured node's check of a parameter set (after the schema's): refuse with a reason."""
        return SetParametersResult(successful=True)

    def deactivate(self) -> None:
        """A node's own part of deactivate, while its outputs still flow: its last messages (the
        plant's and the controller's protective stop)."""

    def on_activate(self, state) -> TransitionCallbackReturn:
        if why := self.intrusion():            # a stranger already there: refused before anything flows
            return self._refuse("activate", ValueError(why))
        stop = getattr(self, "stop", None)
        if stop is not None and stop.engaged:
            self.get_logger().warning(f"activated with its protective stop latched ({stop.reason}): the robot holds "
                                      f"until safety_reset, and a lockstep session's trials are not the scenario's")
        return super().on_activate(state)       # active, its lifecycle publishers

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        try:
            self.deactivate()
        except Exception as e:                 # its protective stop did not go out: it stays active, and says so
            return self._refuse("deactivate", e, "its protective stop failed")
        return super().on_deactivate(state)

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        stop = getattr(self, "stop", None)
        self._carried = stop.reason if stop is not None and stop.engaged else None
        return super().on_cleanup(state)

    def on_shutdown(self, state) -> TransitionCallbackReturn:
        """Shutdown from any state: deactivate first if active (the protective stop), then the node's
        process ends (before the end of its session: said in its last diagnostics)."""
        if self.active:
            self.on_deactivate(state)
        if not (self.done or self.error):
            why = f"shut down (lifecycle) {STOPPED_EARLY}"
            self.get_logger().warning(why)
            self.publish_diagnostics(DiagnosticStatus.WARN, why, state=State.STOPPED_EARLY)
            self.done = True
        return super().on_shutdown(state)

    def _queue_between_trials(self, params) -> None:
        for prm in params:
            if prm.name in P.BETWEEN_TRIALS:
                v = prm.value
                self.pending[prm.name] = tuple(v) if isinstance(v, (list, tuple)) else v
                self.get_logger().info(f"{prm.name} = {self.pending[prm.name]}: from the next trial's start")

    def take_pending(self, trial: int) -> dict:
        """At trial ``trial``'s start (1-based): the queued parameters, now recorded as changed there
        (an aborted trial started again keeps what changed at its first start); empty if none."""
        changed, self.pending = self.pending, {}
        if changed:
            self.parameter_changes.setdefault(trial, {}).update(changed)
            self.get_logger().info(f"trial {trial} runs with {changed}")
        return changed


class LockstepNode(GraphNode):
    """A node of a lockstep graph: every input is the graph's (every message, in order) and a tick's
    inputs are taken only for the tick due; control runs on the ticks' stamps (sim time)."""

    mode = "lockstep"
    #: deactivated mid-session: it cannot be activated again (the ignored inputs of its tick are lost)
    _resumed = False

    def input_qos(self):
        """The graph's own QoS: every message, in order."""
        return topics.GRAPH_QOS

    def on_activate(self, state) -> TransitionCallbackReturn:
        if self._resumed:
            return self._refuse("activate", ValueError(
                "lockstep cannot resume after a deactivation mid-session: the inputs of the tick it was at were "
                "ignored while it was inactive (nothing would move); cleanup and configure the graph to start again"))
        return super().on_activate(state)

    def on_deactivate(self, state) -> TransitionCallbackReturn:
        out = super().on_deactivate(state)
        if not self.active:
            self._resumed = self.watchdog.progress > 0 and not self.done
        return out

    def on_cleanup(self, state) -> TransitionCallbackReturn:
        self._resumed = False
        return super().on_cleanup(state)

class RealtimeNode(GraphNode):
    """A node of a real-time graph: inputs as drivers send them (``inputs.reliability``, volatile,
    stamps on the node clock checked by :meth:`fresh`), diagnostics every second, and Python's
    cyclic collector run between trials only."""

    mode = "realtime"

    def _configure_mode(self) -> None:
        self.gate.limit_age(self.values.get("watchdog.max_age", 0.0), self.values.get("watchdog.max_lead", 0.0))
        self._max_age_ns = self.gate.max_age_ns
        self.diagnostics.restart_period()
        # in every state once configured: an inactive node holding the robot says so
        LifecycleNode.create_timer(self, DIAGNOSTICS_PERIOD_S, self._periodic_diagnostics, clock=self.steady)
        # the first log call of a process costs tens of ms (measured: 24 ms in the controller, at a
        # trial's end: a stale command); made here, before any trial
        self.get_logger().info(f"{self.graph_name}: real time, dt = {self.scenario.dt:g} s")

    def _configured(self) -> None:
        # Python's cyclic collector stops the process for tens of ms when it sweeps the old
        # generation, at any moment of a trial; real time collects between trials instead
        # (collect_garbage), the objects built so far set aside for good
        gc.collect()
        gc.freeze()
        gc.disable()

    def destroy_node(self):
        gc.enable()               # the process may go on (a test's, a composed one): hand the collector back
        return super().destroy_node()

    def collect_garbage(self) -> None:
        """Real time: collect the young generations' cyclic garbage now, while no trial runs (the
        collector is off). Young only: a full sweep of what a process built since its start took
        over 20 ms in the controller, a stale command (the plant's protective stop); the runner
        sweeps and freezes everything once the nodes are built (:func:`runner.run`)."""
        gc.collect(1)
        gc.freeze()

    def input_qos(self):
        """A driver's QoS (``inputs.reliability``, volatile) for the subscriptions to graph topics."""
        return topics.input_qos(self.values["inputs.reliability"])

    def fresh(self, topic: str, stamp_ns: int) -> bool:
        """Whether an input stamped ``stamp_ns`` (node clock, ns) is recent enough to use:
        not older than ``watchdog.max_age`` nor ahead of now by more than ``watchdog.max_lead``;
        otherwise it is rejected and counted."""
        return self.gate.fresh(topic, stamp_ns, self.get_clock().now().nanoseconds)

    def periodic_values(self) -> dict:
        """A node's own figures for its periodic diagnostics (flat: a key, a number or a word)."""
        return {}

    def _periodic_diagnostics(self) -> None:
        """Real time, every second until its end: level and message as ROS tools read them, and flat
        key/value pairs. ERROR: an error, or the robot held (an e-stop, a protective stop); STALE: an
        input it waits for made no progress over the period; WARN: inputs rejected over the period, or a
        node's own figure out of bounds (``periodic_values``' ``_warn``); OK otherwise."""
        if self.done or self.error or self.stop_requested_by:
            return              # its last diagnostics are said: a stop's, the end's or the error's
        stop = getattr(self, "stop", None)
        own = {"e_stop": self.e_stopped, "e_stops": self.e_stops, "protective_stop": bool(stop and stop.engaged),
               "protective_stop_reason": (stop.reason or "") if stop else ""} | self.readers() | self.periodic_values()
        held = "e-stop" if self.e_stopped else (f"{stop.reason}" if stop and stop.engaged else None)
        self.diagnostics.periodic(self.watchdog.progress, self.rejected, self.waiting_for(), own, held)


def _probe(name: str, **kwargs):
    """A short-lived node of ``name`` with the command line and parameter files a node of that name and
    namespace gets (no services, no rosout, no /clock), or None if the ``parameter_overrides`` say it all."""
    own = ("context", "namespace", "cli_args", "use_global_arguments")
    return Node(name, **{k: v for k, v in kwargs.items() if k in own}, enable_rosout=False,
                start_parameter_services=False,
                parameter_overrides=[Parameter("use_sim_time", value=False),
                                     Parameter("start_type_description_service", value=False)])


def mode_of(name: str, default: str, probe=None, **kwargs) -> str:
    """The ``graph.mode`` a node named ``name`` built with Node ``kwargs`` would get: the one among its
    ``parameter_overrides``, else what ``probe`` (:func:`_probe`) reads from the command line and
    parameter files, else ``default``."""
    given = {p.name: p.value for p in kwargs.get("parameter_overrides") or ()}
    if "graph.mode" in given or probe is None:
        return given.get("graph.mode", default)
    return probe.declare_parameter("graph.mode", default, ParameterDescriptor(dynamic_typing=True)).value


class ByMode:
    """A graph node's factory: ``ByMode(name, Lockstep, Realtime)(**kwargs)`` builds the class of the
    node's ``graph.mode`` (:func:`mode_of`); another value builds the lockstep class, whose
    declaration refuses it naming the choices."""

    def __init__(self, name: str, lockstep: type, realtime: type):
        self.name = name
        self.classes = {lockstep.mode: lockstep, realtime.mode: realtime}
        self.lockstep = lockstep

    def __call__(self, **kwargs) -> GraphNode:
        given = {p.name for p in kwargs.get("parameter_overrides") or ()}
        # the probe goes before the node is made: a probe alive beside a node of its name leaves that
        # node's endpoints unnamed in the graph once it goes (the supervisor then calls them strangers).
        # So a node process makes its DDS participant twice (the probe's goes with its context's last node)
        probe = None if "graph.mode" in given else _probe(self.name, **kwargs)
        try:
            mode = mode_of(self.name, self.lockstep.mode, probe, **kwargs)
        finally:
            if probe is not None:
                probe.destroy_node()
        return self.classes.get(mode, self.lockstep)(**kwargs)

    def __repr__(self) -> str:
        return f"ByMode({self.name!r}, {', '.join(c.__name__ for c in self.classes.values())})"
