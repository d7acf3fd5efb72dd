"""``live_view``: the graph's topics, live, to Foxglove (or Lichtblick) over the Foxglove WebSocket
protocol, served by ``foxglove-sdk``.

    live_view --ros-args [-p port:=8765] [-p host:=127.0.0.1] [-p max_rate:=100.0] [-r __ns:=/finger1]

- Every topic with a publisher in the view's namespace (another robot's too with
  ``all_namespaces``; hidden ones skipped) is subscribed, serialized, as the recorder does, once it
  shows up (polled every ``discovery_period`` s), and becomes one channel: message encoding ``cdr``,
  schema ``ros2msg`` with the full definition text the bag stores (:func:`mcap_bag.message_definition`),
  so a viewer decodes it without a ROS install. The graph's own types (``rehab_interfaces``: trial
  summaries, events, safety events, status, K(t)) are defined by the ``.msg`` files that package
  installs under ``ros2_ws/install/rehab_interfaces/share`` (found through ``AMENT_PREFIX_PATH``), the
  wheels' types by the venv's ``share``.
- A viewer never slows the graph: the subscriptions are best effort and volatile (a reliable writer
  never waits for them; a transient-local one serves them too), a topic faster than ``max_rate`` is
  thinned for viewers (a token bucket: bursts of up to :data:`BURST` pass, such as the four nodes'
  diagnostics at once; the rest dropped and counted, the counts logged at the end), and the SDK's
  server sends from its own threads, dropping what a slow or vanished client has not taken (its
  backlog) instead of holding a callback.
- Time: each message's log time and the server time broadcast (10 Hz) are the node clock's (the
  plant's simulated time with ``use_sim_time``); a message that comes before that clock has a time (no
  ``/clock`` yet) is not given, and counted, rather than logged at time 0.
- The server listens on ``host`` (127.0.0.1 by default: a viewer on this machine) and ``port`` (0:
  any free one); the log names the URL to open. It stops with the node.
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import foxglove
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden

from aan_core import params as P
from rehab_runtime import msgs, rosparams, runner

from . import mcap_bag

#: messages of one topic that may pass at once above ``max_rate`` (a burst), before it thins them
BURST = 10
#: what the view subscribes with: it takes what comes and never makes a writer wait
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)


class LiveViewNode(Node):
    """Serves the graph's topics to Foxglove viewers. ``kwargs`` go to :class:`rclpy.node.Node`.
    ``sent`` / ``thinned`` / ``before_clock``: messages per topic given to the server / dropped by
    ``max_rate`` / not given for want of a time (sim time before the first /clock); ``url``:
    where a viewer connects."""

    def __init__(self, node_name: str = P.VIEW, **kwargs):
        kwargs.setdefault("automatically_declare_parameters_from_overrides", False)
        super().__init__(node_name, **kwargs)
        v = rosparams.declare(self, P.VIEW_PARAMS)
        self._all_namespaces = v["all_namespaces"]
        self._rate = v["max_rate"]     # per topic, Hz (0: every message)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._fox = foxglove.Context()
        try:
            self._server = foxglove.start_server(name=f"rehab {self.get_fully_qualified_name()}", host=v["host"],
                                                 port=v["port"], capabilities=[foxglove.Capability.Time],
                                                 supported_encodings=["cdr"], context=self._fox)
        except Exception as e:      # the SDK raises its own error types: a port in use, an address not here
            raise ValueError(f"the live view could not listen on {v['host']}:{v['port']}: {e}") from None
        self.url = f"ws://{v['host']}:{self._server.port}"
        self._channels: dict = {}     # topic → foxglove.Channel
        self._subs: dict = {}
        self._bucket: dict = {}       # topic → (tokens, steady ns of the last refill)
        self.sent: dict = {}
        self.thinned: dict = {}
        self.before_clock: dict = {}  # per topic: messages before the node clock had a time (sim time, no /clock yet)
        self.create_timer(v["discovery_period"], self.discover, clock=self._steady)
        self.create_timer(0.1, self._broadcast_time, clock=self._steady)
        self.discover()
        self.get_logger().info(f"live view on {self.url} (open it in Foxglove: Open connection, Foxglove WebSocket)")

    def _ours(self, topic: str) -> bool:
        return self._all_namespaces or mcap_bag.in_namespace(topic, self.get_namespace())

    def discover(self) -> None:
        """A channel and a subscription for each new topic that has a publisher."""
        for topic, types in self.get_topic_names_and_types():
            if topic in self._subs or topic_or_service_is_hidden(topic) or not self._ours(topic) or len(types) != 1:
                continue
            cls = msgs.message_class(types[0])
            encoding, text = mcap_bag.message_definition(types[0])
            if cls is None or encoding != "ros2msg" or not self.count_publishers(topic):
                continue
            self._channels[topic] = foxglove.Channel(
                topic, message_encoding="cdr", context=self._fox,
                schema=foxglove.Schema(name=types[0], encoding="ros2msg", data=text.encode()))
            self._subs[topic] = self.create_subscription(cls, topic, lambda data, t=topic: self._on_message(t, data),
                                                         VIEW_QOS, raw=True)

    def _on_message(self, topic: str, data: bytes) -> None:
        if self._rate:
            now = self._steady.now().nanoseconds
            tokens, then = self._bucket.get(topic, (float(BURST), now))
            tokens = min(float(BURST), tokens + (now - then) * 1e-9 * self._rate)
            if tokens < 1.0:
                self._bucket[topic] = (tokens, now)
                self.thinned[topic] = self.thinned.get(topic, 0) + 1
                return
            self._bucket[topic] = (tokens - 1.0, now)
        now = self.get_clock().now().nanoseconds
        if now <= 0:                # sim time before the first /clock: no time to log it at, so not given
            self.before_clock[topic] = self.before_clock.get(topic, 0) + 1
            return
        self._channels[topic].log(bytes(data), log_time=now)
        self.sent[topic] = self.sent.get(topic, 0) + 1

    def _broadcast_time(self) -> None:
        now = self.get_clock().now().nanoseconds
        if now > 0:
            self._server.broadcast_time(now)

    def destroy_node(self):
        self._server.stop()
        if self.context.ok():       # after SIGTERM the context is down: the counts go to stdout alone
            self.get_logger().info(f"live view stopped: sent {sum(self.sent.values())} messages to the server, "
                                   f"thinned {sum(self.thinned.values())} (max_rate), {sum(self.before_clock.values())} "
                                   f"before the clock had a time")
        else:
            print(f"live view stopped: sent {sum(self.sent.values())}, thinned {sum(self.thinned.values())}, "
                  f"{sum(self.before_clock.values())} before the clock", flush=True)
        return super().destroy_node()


def play_bag(path: str, host: str = "127.0.0.1", port: int = 8765, speed: float = 1.0, say=print,
             linger_s: float = 3.0) -> dict:
    """Serve a recorded bag to Foxglove viewers the way :class:`LiveViewNode` serves a session: a channel
    per topic with the bag's own schemas, each message at its log time (``speed``: times real time;
    0: as fast as it goes), the server time broadcast along. Playing starts when the first viewer
    subscribes (it sees the session from its start) and the server stops ``linger_s`` after the last
    message (what its queues still hold goes out first; with ``speed`` 0 a viewer slower than the bag
    loses what overflows the SDK's per-client backlog); returns ``{"url", "messages"}``. Ctrl-C
    (KeyboardInterrupt or the caller's signal) stops it."""
    fox = foxglove.Context()
    subscribed = threading.Event()

    class FirstViewer(foxglove.ServerListener):
        def on_subscribe(self, client, channel) -> None:
            subscribed.set()

    # the bounded reader (mcap_bag): a chunk past its bounds, wherever the file puts it, is refused unread
    report, schemas, chans, messages = mcap_bag.bounded_messages(path)
    if report.refused:
        raise ValueError(f"{path}: {report.refused}")
    if not report.complete:
        raise ValueError(f"{path} is not a complete MCAP file ({report.stopped_by or 'no footer'}): "
                         f"`bag recover` it first")
    messages.sort(key=lambda m: m.log_time)
    try:
        server = foxglove.start_server(name=f"rehab bag {Path(path).name}", host=host, port=port,
                                       capabilities=[foxglove.Capability.Time], supported_encodings=["cdr"],
                                       server_listener=FirstViewer(), context=fox)
    except Exception as e:      # the SDK's own error types: a port in use, an address not here
        raise ValueError(f"the bag view could not listen on {host}:{port}: {e}") from None
    try:
        channels = {cid: foxglove.Channel(ch.topic, message_encoding=ch.message_encoding, context=fox,
                                          schema=foxglove.Schema(name=schemas[ch.schema_id].name,
                                                                 encoding=schemas[ch.schema_id].encoding,
                                                                 data=schemas[ch.schema_id].data))
                    for cid, ch in chans.items() if ch.schema_id in schemas}
        url = f"ws://{host}:{server.port}"
        say(f"bag view on {url}: {Path(path).name} at {speed:g}x once a viewer subscribes (Ctrl-C ends it)")
        while not subscribed.wait(0.2):
            pass
        t0 = first = None
        last_time = 0
        sent = 0
        for message in messages:
            if message.channel_id not in channels:
                continue
            t0, first = (time.monotonic(), message.log_time) if t0 is None else (t0, first)
            if speed > 0 and (wait := t0 + (message.log_time - first) / 1e9 / speed - time.monotonic()) > 0:
                time.sleep(wait)        # the bag's own pace
            channels[message.channel_id].log(message.data, log_time=message.log_time)
            sent += 1
            if message.log_time - last_time > 100_000_000:
                server.broadcast_time(message.log_time)
                last_time = message.log_time
        time.sleep(linger_s)        # the server's queues drain to the viewers before it stops
        return {"url": url, "messages": sent}
    finally:
        server.stop()


def main(args=None) -> int:
    return runner.run([LiveViewNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
