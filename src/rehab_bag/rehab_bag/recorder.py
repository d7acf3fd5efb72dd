"""``bag_recorder``: records every topic of the graph, serialized, to one rosbag2-compatible MCAP file.

    bag_recorder --ros-args [--params-file scenario.yaml] -p output:=run.mcap [-p compression:=zstd] ...

- Subscribes right away to every topic of :data:`topics.GRAPH_TOPICS` and to the graph nodes'
  lifecycle ``transition_event`` topics (relative names resolved in
  the node's namespace, and in each robot's namespace of a ``robots_file``), so that the plant, which waits for ``graph.state_subscribers`` matched
  ``joint_states`` subscriptions, does not start before the recorder listens. Every other topic is
  subscribed once it shows up in the graph with a publisher (polled every ``discovery_period`` s),
  if it is in the recorder's namespace (another robot's graph is not; ``all_namespaces`` records
  them too); hidden topics (a name part starting with ``_``) are skipped.
- QoS: reliable and ``KEEP_LAST`` with depth ≥ 1000 (as :data:`topics.GRAPH_QOS`), so that a burst
  never overwrites an unread sample. Early graph topics use the QoS their publishers are built
  with (transient local, except ``/clock``, which is volatile); discovered
  topics are adapted to their publishers as rosbag2 does (transient local only if every publisher
  offers it, best effort if any publisher is best effort). A subscription that a later publisher
  is incompatible with is recreated with the adapted QoS (and a warning).
- Messages are stored as received (CDR). ``log_time`` = receive time (system clock, ns since the
  epoch, as rosbag2's default). ``publish_time`` = receive time too, unless
  ``source_timestamps:=true``: then it is the publisher's source timestamp from rmw's message info.
  That needs rclpy's SingleThreadedExecutor (``main()`` then uses it): rclpy 7.1.6's EventsExecutor
  fails with ``SystemError`` on a subscription callback that takes the message info.
- Channel metadata: ``offered_qos_profiles`` from ``get_publishers_info_by_topic`` at the topic's
  first message, ``topic_type_hash`` from ``share/<pkg>/msg/<Type>.json``.
- The scenario: every parameter of the graph's schema (:data:`rehab_runtime.settings.SCHEMA`: the
  experiment's and the graph's settings) is declared, so a
  session's parameter file (``/**`` and ``bag_recorder:`` sections) is accepted; the values given
  are validated into a Scenario and stored, resolved, as the metadata record ``rehab_scenario``
  (``scenario_name``, ``parameters_yaml`` = a parameter file with every value under ``/**``,
  ``error`` if it did not validate). Unknown parameters in the file are ignored.
- Chunks are closed at ``chunk_size`` bytes or after ``max_chunk_interval`` s, whichever is first,
  so a SIGKILL loses at most about that much; ``bagtool recover`` completes such a file.
- SIGINT/SIGTERM close the file (chunk, final rosbag2 metadata, summary, footer) and print one JSON
  line to stdout: ``{"event": "bag_closed", "output": ..., "messages": N, "topics": {name: count}}``.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import yaml
from diagnostic_msgs.msg import DiagnosticStatus
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
)
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from rclpy.validate_namespace import validate_namespace

from aan_core import scenario as S
from aan_core import safe_yaml
from rehab_runtime import msgs, rosparams, runner, settings, topics

from . import mcap_bag

NODE_NAME = settings.RECORDER
# The recorder's queues are 10x the graph's: its Python callback may fall seconds behind a 1 kHz
# graph on a loaded machine, and a KEEP_LAST reader drops what overflows its queue.
MIN_DEPTH = 10 * topics.GRAPH_QOS.depth     # 10000

def _deep(reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL, depth=MIN_DEPTH):
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=max(MIN_DEPTH, int(depth)),
                      reliability=reliability, durability=durability)


def early_qos(relative_name: str, driver_shaped: bool = False) -> QoSProfile:
    """QoS of the subscription to a graph topic made before its publishers exist: the durability
    its publisher offers (a transient-local reader would match no volatile writer, e.g. /clock's, or
    joint_states of a plant in ros2_control shape: :func:`topics.qos_of`)."""
    offered = topics.qos_of(relative_name, driver_shaped)
    return _deep(offered.reliability, offered.durability)


def adapted_qos(publishers) -> QoSProfile:
    """rosbag2's rule: the strongest QoS every publisher offers (reliable / transient local only if
    all offer it), depth ≥ 1000."""
    offered = [p.qos_profile for p in publishers]
    reliable = all(q.reliability == ReliabilityPolicy.RELIABLE for q in offered)
    tl = bool(offered) and all(q.durability == DurabilityPolicy.TRANSIENT_LOCAL for q in offered)
    depth = max([MIN_DEPTH] + [q.depth for q in offered if q.history == HistoryPolicy.KEEP_LAST])
    return _deep(ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
                 DurabilityPolicy.TRANSIENT_LOCAL if tl else DurabilityPolicy.VOLATILE, depth)


def scenario_record(name: str, given: dict) -> dict:
    """The ``rehab_scenario`` metadata record for scenario parameters ``given`` (ROS name → value):
    ``scenario_name``, ``parameters_yaml`` (a parameter file, every resolved value under ``/**``;
    :func:`aan_core.scenario.parse_param_file` reads it) and ``error`` if they do not validate
    (then the values as given)."""
    rec = {"scenario_name": name}
    try:
        sc = settings.build(name or "scenario", {k: tuple(x) if isinstance(x, list) else x for k, x in given.items()})
        values = sc.to_param_file()["/**"]["ros__parameters"]
    except (S.ScenarioError, ValueError) as e:
        values, rec["error"] = dict(given), str(e)
    rec["parameters_yaml"] = yaml.safe_dump({"/**": {"ros__parameters": values}}, sort_keys=True)
    return rec


def read_robots_file(path: str) -> dict:
    """Parameter ``robots_file`` (several robots, one bag): YAML ``{namespace: {scenario_name,
    parameters}}``, checked; ValueError naming what is wrong with the file."""
    try:
        robots = safe_yaml.load(Path(path).read_text(), f"robots_file {path}")
    except OSError as e:
        raise ValueError(f"robots_file {path}: {e}") from None
    if not isinstance(robots, dict) or not all(isinstance(r, dict) and isinstance(r.get("parameters"), dict)
                                               for r in robots.values()):
        raise ValueError(f"robots_file {path}: not a mapping of namespace to {{scenario_name, parameters}}")
    for ns in robots:               # each becomes a namespace of topic names: a valid one, not the root
        key = mcap_bag.namespace_key(str(ns))
        try:
            validate_namespace(key)
        except Exception:           # rclpy's InvalidNamespaceException (no ValueError)
            key = None
        if not key:
            raise ValueError(f"robots_file {path}: {ns!r} is not a robot's namespace (a ROS name below the root, "
                             f"e.g. finger1)")
    return robots


def robot_records(robots: dict) -> dict:
    """The metadata records of several robots' scenarios (:func:`read_robots_file`):
    ``{"rehab_scenario/<namespace>": record}``."""
    return {mcap_bag.robot_record_name(ns): scenario_record(str(r.get("scenario_name", "")), r["parameters"])
            | {"namespace": mcap_bag.namespace_key(ns)} for ns, r in robots.items()}


def robot_graphs(robots: dict) -> list[tuple[str, bool]]:
    """``[(namespace, driver_shaped)]`` of several robots (:func:`read_robots_file`): each robot's
    graph is subscribed to in its namespace before it starts, as the recorder's own."""
    return [(mcap_bag.namespace_key(ns), r["parameters"].get("graph.mode") == "realtime"
             and r["parameters"].get("command.shape") == "float64_multi_array") for ns, r in robots.items()]


class BagRecorderNode(Node):
    """Records every topic to ``output``. ``kwargs`` go to :class:`rclpy.node.Node` (``context=``,
    ``parameter_overrides=``, ``namespace=``...). The file is closed by :meth:`close` or
    :meth:`destroy_node`."""

    def __init__(self, node_name: str = NODE_NAME, **kwargs):
        # Overrides are not declared wholesale: the recorder declares its own parameters (with
        # descriptors) and the scenario schema's; anything else in a parameter file is ignored.
        kwargs.setdefault("automatically_declare_parameters_from_overrides", False)
        super().__init__(node_name, **kwargs)
        self._writer: mcap_bag.BagWriter | None = None
        self._subs: dict = {}            # topic → Subscription
        self._sub_qos: dict = {}         # topic → QoSProfile it was created with
        self._types: dict = {}           # topic → pkg/msg/Type
        self._pub_counts: dict = {}      # topic → publisher count at the last compatibility check
        self._skipped: set = set()       # topics warned about once
        self.closed_info: dict | None = None
        unknown = rosparams.unknown_parameters(self, also=settings.RECORDER_PARAMS)
        if unknown:         # a recorder takes any parameter file; a misspelled setting is at least named
            self.get_logger().warning(f"ignoring unknown parameters {unknown}")
        v = rosparams.declare(self, settings.RECORDER_PARAMS)      # refused with the reason if out of range
        self._all_namespaces = v["all_namespaces"]
        self.output = Path(v["output"]) if v["output"] else None
        if self.output is None:
            raise ValueError("parameter 'output' is required (-p output:=PATH.mcap)")
        if self.output.exists() and (self.output.is_dir() or self.output.stat().st_size > 0):
            # an empty file is a name reserved for this recording (./rehab session reserves its bag's)
            raise ValueError(f"output {self.output} exists already; remove it or choose another path")
        self.source_timestamps = bool(v["source_timestamps"])
        self.scenario_record = self._scenario_record(v["scenario_name"])
        robots = read_robots_file(v["robots_file"]) if v["robots_file"] else {}
        self.robot_records = robot_records(robots)
        driver = (self.get_parameter("graph.mode").value == "realtime"
                  and self.get_parameter("command.shape").value == "float64_multi_array")

        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._writer = mcap_bag.BagWriter(
            self.output, compression=v["compression"], chunk_size=v["chunk_size"],
            max_chunk_interval=v["max_chunk_interval"], clock_ns=lambda: steady.now().nanoseconds,
            ros_distro=os.environ.get("ROS_DISTRO") or "jazzy").open()
        try:
            if self.scenario_record:
                self._writer.add_metadata(mcap_bag.SCENARIO_RECORD, self.scenario_record)
            for name, rec in self.robot_records.items():
                self._writer.add_metadata(name, rec)
            # joint_states last: the plant starts once that one is matched, by then the others exist
            # (the volatile /clock first: it has no history to catch up from)
            order = sorted(topics.GRAPH_TOPICS.items(),
                           key=lambda kv: (kv[0] == topics.JOINT_STATES, kv[0] != topics.CLOCK))
            # its own namespace's graph, and each robot's of a robots_file in theirs: a robot's way down
            # (volatile transition events) is not left to a discovery that a busy machine may delay
            graphs = [(self.resolve_topic_name, driver)] + [
                (lambda rel, ns=ns: f"{ns}/{rel}", shaped) for ns, shaped in robot_graphs(robots)]
            for resolve, shaped in graphs:
                for rel, type_name in order:
                    self._subscribe(resolve(rel), type_name, early_qos(rel, shaped))
                # the nodes' lifecycle transitions: volatile, published while the graph is brought up
                for rel, type_name in topics.TRANSITION_EVENTS.items():
                    self._subscribe(resolve(rel), type_name, _deep(durability=DurabilityPolicy.VOLATILE))
            self._discovery = self.create_timer(v["discovery_period"], self._paced_discovery, clock=steady)
            # what it has written so far, so a session can wait until every message published is in
            self._status_pub = self.create_publisher(DiagnosticStatus, topics.RECORDER_STATUS, 10)
            self._status_timer = self.create_timer(topics.RECORDER_STATUS_PERIOD_S, self._publish_status,
                                                   clock=steady)
            if v["max_chunk_interval"] > 0:
                self._chunk_timer = self.create_timer(max(0.005, v["max_chunk_interval"] / 4),
                                                      self._writer.poll, clock=steady)
        except BaseException:
            self.close()
            raise
        self.get_logger().info(f"recording to {self.output} ({v['compression']}, chunks of "
                               f"{v['chunk_size']} B or {v['max_chunk_interval']} s)")

    # -- scenario -----------------------------------------------------------------------------------
    def _scenario_record(self, name: str) -> dict:
        """Declare every scenario-schema parameter (any type: the file's values are checked by the
        scenario builder, not here) and return the ``rehab_scenario`` record ({} if none was given)."""
        given = {}
        for spec in settings.SCHEMA.params:
            d = ParameterDescriptor(name=spec.name, dynamic_typing=True, read_only=True,
                                    description=spec.describe() + " (recorded with the bag, not used)")
            value = self.declare_parameter(spec.name, None, d).value
            if value is not None:
                given[spec.name] = list(value) if not isinstance(value, (str, bool, int, float)) else value
        if not given:
            return {}
        # whose scenario it is: the recorder's namespace (bag info marks a namespace no session wrote)
        rec = scenario_record(name, given) | {"namespace": mcap_bag.namespace_key(self.get_namespace())}
        if "error" in rec:
            self.get_logger().warning(f"the scenario parameters do not validate ({rec['error']}); "
                                      f"recording them as given")
        return rec

    # -- subscriptions ------------------------------------------------------------------------------
    def _subscribe(self, topic: str, type_name: str, qos: QoSProfile) -> bool:
        if topic in self._subs:     # one subscription per topic (a robot of a robots_file in its own namespace)
            return False
        cls = msgs.message_class(type_name)
        if cls is None:
            self._warn_once(topic, f"not recording {topic}: type {type_name} is not installed here")
            return False
        if self.source_timestamps:
            cb = lambda data, info, t=topic: self._on_message(t, data, info.get("source_timestamp"))  # noqa: E731
        else:
            cb = lambda data, t=topic: self._on_message(t, data)  # noqa: E731
        self._subs[topic] = self.create_subscription(cls, topic, cb, qos, raw=True)
        self._sub_qos[topic] = qos
        self._types[topic] = type_name
        return True

    def _paced_discovery(self) -> None:
        """:meth:`discover`, the next one ``discovery_period`` after this one ends: graph queries
        that a loaded machine makes slower than their period do not run back to back (a periodic
        timer that overruns is due again at once), so the recorder's writes keep their turns."""
        try:
            self.discover()
        finally:
            self._discovery.reset()     # the next call a period from now

    def discover(self) -> None:
        """Subscribe to new topics that have publishers; re-subscribe where a publisher is incompatible."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs:
                self._check_compatible(topic)
                continue
            if topic_or_service_is_hidden(topic) or topic in self._skipped or not self._ours(topic):
                continue
            if len(types) != 1:
                self._warn_once(topic, f"not recording {topic}: it has several types {types}")
                continue
            pubs = self.get_publishers_info_by_topic(topic)
            if pubs and self._subscribe(topic, types[0], adapted_qos(pubs)):
                self._pub_counts[topic] = len(pubs)
                self.get_logger().info(f"recording {topic} ({types[0]})")

    def _ours(self, topic: str) -> bool:
        """Whether a discovered ``topic`` is this recorder's to record: in its namespace (another
        robot's graph is not), or any with ``all_namespaces``."""
        return self._all_namespaces or mcap_bag.in_namespace(topic, self.get_namespace())

    def _check_compatible(self, topic: str) -> None:
        n = self.count_publishers(topic)
        if n == self._pub_counts.get(topic):
            return
        self._pub_counts[topic] = n
        pubs = self.get_publishers_info_by_topic(topic)
        bad = [p for p in pubs if p.topic_type == self._types[topic] and
               qos_check_compatible(p.qos_profile, self._sub_qos[topic])[0] == QoSCompatibility.ERROR]
        if not bad:
            return
        qos = adapted_qos([p for p in pubs if p.topic_type == self._types[topic]])
        self.get_logger().warning(
            f"{topic}: publisher {bad[0].node_namespace.rstrip('/')}/{bad[0].node_name} offers QoS incompatible "
            f"with the recorder's; re-subscribing {qos.reliability.name.lower()}/{qos.durability.name.lower()}")
        self.destroy_subscription(self._subs.pop(topic))
        self._subscribe(topic, self._types[topic], qos)

    def _warn_once(self, topic: str, text: str) -> None:
        if topic not in self._skipped:
            self._skipped.add(topic)
            self.get_logger().warning(text)

    # -- messages -----------------------------------------------------------------------------------
    def _on_message(self, topic: str, data: bytes, source_ns: int | None = None) -> None:
        now = time.time_ns()
        w = self._writer
        if w is None or not w.is_open:
            return
        if not w.has_topic(topic):
            pubs = [p for p in self.get_publishers_info_by_topic(topic) if p.topic_type == self._types[topic]]
            want = mcap_bag.type_hash(self._types[topic])
            seen = {str(p.topic_type_hash) for p in pubs} - {want}
            if want and seen:
                self.get_logger().warning(f"{topic}: publishers' type hash {seen} differs from the installed "
                                          f"{want} (recorded: the installed one)")
            w.add_topic(topic, self._types[topic], offered_qos_profiles=[p.qos_profile for p in pubs],
                        type_hash=want)
        w.write(topic, data, now, source_ns if source_ns else now)

    def _publish_status(self) -> None:
        self._status_pub.publish(msgs.recorder_status(self.counts))

    @property
    def counts(self) -> dict:
        """Messages written per topic so far."""
        return dict(self._writer.counts) if self._writer is not None else {}

    # -- end ------------------------------------------------------------------------------------------
    def close(self) -> dict | None:
        """Close the bag (idempotent); returns and prints ``{"event": "bag_closed", ...}``."""
        w = self._writer
        if w is None or not w.is_open:
            return self.closed_info
        w.close()
        self.closed_info = {"event": "bag_closed", "output": str(self.output), "messages": w.message_count,
                            "topics": dict(w.counts), "chunks_closed_by_interval": w.chunks_closed_by_interval}
        line = json.dumps(self.closed_info, sort_keys=True)
        print(line, flush=True)
        if self.context.ok():   # after SIGTERM the context is shut down: rcl could not send it to /rosout
            self.get_logger().info(f"closed {self.output}: {w.message_count} messages")
        return self.closed_info

    def destroy_node(self):
        self.close()
        return super().destroy_node()


def main(args=None) -> int:
    # see the module docstring: message info needs the SingleThreadedExecutor
    return runner.run([BagRecorderNode], args, executor_for=lambda nodes: SingleThreadedExecutor()
                      if nodes[0].source_timestamps else runner.make_executor())


if __name__ == "__main__":
    raise SystemExit(main())
