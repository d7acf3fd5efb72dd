"""``live_view``: the graph's topics, live, to Foxglove (or Lichtblick) over the Foxglove WebSocket
protocol, served by ``foxglove-sdk``.

    live_view --ros-args [-p port:=8765] [-p host:=127.0.0.1] [-p max_rate:=100.0] [-r __ns:=/finger1]
              [-p client_publish:=true [-p publish_namespaces:=[/finger1,/finger2]]]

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
- The view listens on ``host`` (127.0.0.1 by default: a viewer on this machine) and ``port`` (0:
  any free one); the log names the URL to open. It stops with the node. It takes a client that
  offers the subprotocol ``foxglove.sdk.v1`` (today's Foxglove, newer Lichtblick releases) or
  ``foxglove.websocket.v1`` (the same protocol's earlier name: older Foxglove Studio and Lichtblick
  releases): foxglove-sdk's server takes the first alone, so a thin front (:class:`Front`) stands
  before it. A client that offers neither is refused (HTTP 400), said in one line of the log.
- ``client_publish`` (off by default): the server advertises the ClientPublish capability and a
  client may publish to the operator topics of the view's namespace (``e_stop``, ``safety_reset``,
  ``trial_manager/command``; ``publish_namespaces``: those of other namespaces instead, one view of
  several robots), with their own types, JSON or CDR encoded; the view publishes what it
  decodes with the graph's QoS for them (``COMMAND_QOS``). Any other channel a client advertises is
  refused (a line in the log naming it, a warning status to the clients, counted), and nothing of it
  is published.
"""
from __future__ import annotations

import asyncio
import json
import logging
import threading
import time
from pathlib import Path

import foxglove
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import deserialize_message
from rclpy.topic_or_service_is_hidden import topic_or_service_is_hidden
from websockets.asyncio.client import connect
from websockets.asyncio.server import serve
from websockets.exceptions import ConnectionClosed, InvalidHandshake, NegotiationError

from rehab_runtime import msgs, rosparams, runner, settings, topics

from . import mcap_bag

#: messages of one topic that may pass at once above ``max_rate`` (a burst), before it thins them
BURST = 10
#: what the view subscribes with: it takes what comes and never makes a writer wait
VIEW_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                      durability=DurabilityPolicy.VOLATILE)
#: the subprotocol foxglove-sdk's server speaks, and the same protocol's earlier name, which older Foxglove
#: Studio and Lichtblick releases offer (of these, in this order, the front takes the first a client offers)
SDK_SUBPROTOCOL = "foxglove.sdk.v1"
SUBPROTOCOLS = (SDK_SUBPROTOCOL, "foxglove.websocket.v1")
#: the encodings a client may publish in: JSON first, as a client picks the first of them it can write
#: and JSON needs no message definition on its side (a CDR writer needs the type's)
PUBLISH_ENCODINGS = ("json", "cdr")
#: s the view waits, before it listens, for its operator publishers to match a reader each
OPERATOR_MATCH_S = 20.0
#: s a closing connection of the front waits for the other side's close (the view stopping, a client
#: that no longer reads): then the connection is dropped, as the SDK's server drops one at once
CLOSE_TIMEOUT_S = 2.0
#: the websockets package's own log: each refusal and failure is said here in one line instead
_QUIET = logging.getLogger(f"{__name__}.front")
_QUIET.addHandler(logging.NullHandler())
_QUIET.propagate = False


class Front:
    """The view's WebSocket endpoint on ``host``:``port``. foxglove-sdk 0.30.3 (the newest release)
    accepts the subprotocol ``foxglove.sdk.v1`` alone (HTTP 400 "Missing expected
    sec-websocket-protocol header" to a client offering ``foxglove.websocket.v1``) and has no option for
    another, so the SDK's server listens on 127.0.0.1:``upstream_port`` and this front (the
    ``websockets`` package) accepts either name and relays every frame unchanged, both ways, each
    client over a connection of its own to the SDK's server: the two names are one protocol.

    A client that does not read holds only its own relay: a send to it waits (the ``websockets`` write
    buffer, 32 KiB), its relay then stops reading the SDK's server, which drops for that client as it
    does for any slow one (its backlog). ``refused``: handshakes refused (no subprotocol of ours
    offered), each kind said once through ``say``; ``port``: where it listens."""

    def __init__(self, host: str, port: int, upstream_port: int, say=print):
        self._upstream = f"ws://127.0.0.1:{upstream_port}"
        self._say = say
        self.refused = 0
        self._offers_said: set = set()
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, name="live view front", daemon=True)
        self._thread.start()
        try:
            self._server = asyncio.run_coroutine_threadsafe(self._listen(host, port), self._loop).result(timeout=10)
        except BaseException:
            self._end_loop()
            raise
        self.port = self._server.sockets[0].getsockname()[1]

    async def _listen(self, host: str, port: int):
        return await serve(self._relay, host, port, subprotocols=list(SUBPROTOCOLS), select_subprotocol=self._select,
                           compression=None, max_size=None, ping_interval=None, close_timeout=CLOSE_TIMEOUT_S,
                           logger=_QUIET)

    def _select(self, connection, offered):
        for name in SUBPROTOCOLS:
            if name in offered:
                return name
        self.refused += 1
        if (key := tuple(offered)) not in self._offers_said:
            self._offers_said.add(key)
            self._say(f"refused a client offering {', '.join(offered) or 'no subprotocol'}: the view speaks "
                      f"{' or '.join(SUBPROTOCOLS)} (HTTP 400)")
        raise NegotiationError(f"this server speaks {' or '.join(SUBPROTOCOLS)}")

    async def _relay(self, client) -> None:
        try:
            async with connect(self._upstream, subprotocols=[SDK_SUBPROTOCOL], compression=None, max_size=None,
                               ping_interval=None, open_timeout=10, close_timeout=CLOSE_TIMEOUT_S, proxy=None,
                               logger=_QUIET) as sdk:
                up, down = asyncio.create_task(_pipe(client, sdk)), asyncio.create_task(_pipe(sdk, client))
                await asyncio.wait((up, down), return_when=asyncio.FIRST_COMPLETED)
                for task in (up, down):     # one side closed: the other goes too
                    task.cancel()
                await asyncio.gather(up, down, return_exceptions=True)
                # the SDK's answer to our close comes behind what it still sends: read and drop that
                # (a reader that stops reading would wait out the close timeout)
                drop = asyncio.create_task(_pipe(sdk, None))
                await sdk.close()
                await drop
        except (OSError, TimeoutError, InvalidHandshake) as e:
            self._say(f"a client could not be relayed to the view's server: {e}")
            await client.close(1011, "the live view's server is not reachable")
        except Exception as e:          # the loop's thread has no one to show a traceback to
            self._say(f"a client's relay failed: {type(e).__name__}: {e}")

    def stop(self) -> None:
        """Close the listening socket and every client's connection (1001), end what is left of the
        relays, then the loop."""
        if self._loop.is_closed():
            return

        async def close():
            self._server.close()
            await self._server.wait_closed()
        for step, bound in ((close, CLOSE_TIMEOUT_S + 3.0), (_cancel_the_rest, 5.0)):
            try:
                asyncio.run_coroutine_threadsafe(step(), self._loop).result(timeout=bound)
            except (TimeoutError, RuntimeError):
                pass                    # stopping anyway
        self._end_loop()

    def _end_loop(self) -> None:
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(timeout=5)
        if not self._loop.is_running():
            self._loop.close()


async def _cancel_the_rest() -> None:
    """End every task of the loop but this one, as asyncio.run does before it closes a loop: a task
    left pending would be finalised later, on a closed loop, from whatever code the collector interrupts."""
    left = [t for t in asyncio.all_tasks() if t is not asyncio.current_task()]
    for task in left:
        task.cancel()
    await asyncio.gather(*left, return_exceptions=True)


async def _pipe(src, dst) -> None:
    """Every message of ``src`` to ``dst`` (text stays text, binary binary; None: dropped) until either
    closes."""
    try:
        async for message in src:
            if dst is not None:
                await dst.send(message)
    except ConnectionClosed:
        pass


def start_server(*, name: str, host: str, port: int, capabilities: list, supported_encodings: list,
                 context, server_listener=None, say=print):
    """foxglove-sdk's server on a free port of 127.0.0.1 and a :class:`Front` for it on
    ``host``:``port``; ``(server, front)``. ValueError in one line if either cannot listen."""
    try:
        server = foxglove.start_server(name=name, host="127.0.0.1", port=0, capabilities=capabilities,
                                       supported_encodings=supported_encodings, server_listener=server_listener,
                                       context=context)
    except Exception as e:      # the SDK raises its own error types
        raise ValueError(f"could not start foxglove-sdk's server: {e}") from None
    try:
        front = Front(host, port, server.port, say)
    except (OSError, TimeoutError) as e:      # a port in use, an address not here
        server.stop()
        raise ValueError(f"could not listen on {host}:{port}: {getattr(e, 'strerror', None) or e}") from None
    return server, front


def _from_json(cls, value):
    """A ``cls`` message from a client's JSON object (field by field, nested messages too); ValueError
    naming a field the type does not have or a value it does not take. The generated setters check
    types and ranges only when asked (``check_fields``; ROS_PYTHON_CHECK_FIELDS is off by default):
    asked here, a string for a bool is refused rather than published as false."""
    if not isinstance(value, dict):
        raise ValueError(f"{cls.__name__} is a JSON object, not {type(value).__name__}")
    msg = cls(check_fields=True)
    fields = msg.get_fields_and_field_types()
    for key, v in value.items():
        if key not in fields:
            raise ValueError(f"{cls.__name__} has no field {key!r}")
        current = getattr(msg, key)
        if hasattr(current, "get_fields_and_field_types"):
            v = _from_json(type(current), v)
        elif fields[key].startswith(("double", "float", "sequence<double", "sequence<float")):
            v = _floats(v)
        try:
            setattr(msg, key, v)
        except (AssertionError, TypeError, ValueError) as e:
            raise ValueError(f"{cls.__name__}.{key}: {v!r} is not a {fields[key]} ({e})") from None
    return msg


def _floats(v):
    """JSON writes 1.0 as 1: an integer where a float goes is that float (bool is not a number here)."""
    if isinstance(v, list):
        return [_floats(x) for x in v]
    return float(v) if isinstance(v, int) and not isinstance(v, bool) else v


def _full_type(name: str) -> str:
    """``pkg/msg/Type`` of ``pkg/Type`` or ``pkg/msg/Type``."""
    parts = name.split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name


class _ClientPublishing(foxglove.ServerListener):
    """The SDK's calls about clients' channels, from its own threads, to the view."""

    def __init__(self, view: "LiveViewNode"):
        self.view = view

    def on_client_advertise(self, client, channel) -> None:
        self.view.client_advertised(client.id, channel)

    def on_client_unadvertise(self, client, client_channel_id) -> None:
        self.view.client_unadvertised(client.id, client_channel_id)

    def on_message_data(self, client, client_channel_id, data) -> None:
        self.view.client_message(client.id, client_channel_id, data)


class LiveViewNode(Node):
    """Serves the graph's topics to Foxglove viewers. ``kwargs`` go to :class:`rclpy.node.Node`.
    ``sent`` / ``thinned`` / ``before_clock``: messages per topic given to the server / dropped by
    ``max_rate`` / not given for want of a time (sim time before the first /clock); ``url``:
    where a viewer connects. With ``client_publish``: ``published`` (per topic, what clients sent
    that the view published), ``refused_channels`` / ``refused_messages`` (per topic a client named:
    its channels refused, the messages sent on them), ``undecodable`` (per operator topic: messages
    that did not decode to its type, not published), ``unheard`` (of ``published``, those sent while
    no reader was matched: they reached no one)."""

    def __init__(self, node_name: str = settings.VIEW, **kwargs):
        kwargs.setdefault("automatically_declare_parameters_from_overrides", False)
        super().__init__(node_name, **kwargs)
        v = rosparams.declare(self, settings.VIEW_PARAMS)
        self._all_namespaces = v["all_namespaces"]
        self._rate = v["max_rate"]     # per topic, Hz (0: every message)
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._lock = threading.Lock()  # the SDK calls about clients' channels from its own threads
        # operator topic (resolved) → (type, class, publisher): made now, so that discovery has matched
        # the graph's subscribers before a client's first message (a volatile writer's sample is lost
        # to a reader not yet matched)
        self._operator: dict = {}
        if v["client_publish"]:
            for ns in v["publish_namespaces"]:
                for t in topics.OPERATOR_TOPICS:
                    name, cls = topics.GRAPH_TOPICS[t], msgs.message_class(topics.GRAPH_TOPICS[t])
                    try:
                        topic = self.resolve_topic_name(t if ns == "." else f"{ns.rstrip('/')}/{t}")
                    except Exception:       # rclpy's own error types for a name that is not one
                        raise ValueError(f"publish_namespaces: {ns!r} is not a namespace") from None
                    self._operator[topic] = (name, cls, self.create_publisher(cls, topic, topics.COMMAND_QOS))
            self._await_operator_readers()
        self._client_channels: dict = {}   # (client id, its channel id) → (topic, encoding; None: refused)
        self.published: dict = {}
        self.unheard: dict = {}
        self.refused_channels: dict = {}
        self.refused_messages: dict = {}
        self.undecodable: dict = {}
        self._fox = foxglove.Context()
        caps = [foxglove.Capability.Time, *([foxglove.Capability.ClientPublish] if self._operator else [])]
        try:
            self._server, self._front = start_server(
                name=f"rehab {self.get_fully_qualified_name()}", host=v["host"], port=v["port"], capabilities=caps,
                supported_encodings=list(PUBLISH_ENCODINGS) if self._operator else ["cdr"], context=self._fox,
                server_listener=_ClientPublishing(self) if self._operator else None,
                say=self.get_logger().warning)
        except ValueError as e:
            raise ValueError(f"the live view {e}") from None
        self.url = f"ws://{v['host']}:{self._front.port}"
        self._channels: dict = {}     # topic → foxglove.Channel
        self._subs: dict = {}
        self._bucket: dict = {}       # topic → (tokens, steady ns of the last refill)
        self.sent: dict = {}
        self.thinned: dict = {}
        self.before_clock: dict = {}  # per topic: messages before the node clock had a time (sim time, no /clock yet)
        self.create_timer(v["discovery_period"], self.discover, clock=self._steady)
        self.create_timer(0.1, self._broadcast_time, clock=self._steady)
        self.discover()
        publish = (f"; clients may publish to {', '.join(sorted(self._operator))}" if self._operator
                   else "; no client publishing")
        self.get_logger().info(f"live view on {self.url} (open it in Foxglove: Open connection, Foxglove WebSocket; "
                               f"subprotocol {' or '.join(SUBPROTOCOLS)}{publish})")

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

    def _await_operator_readers(self) -> None:
        """Before the server listens: each operator publisher matched with every reader discovery
        knows of (at least one), for :data:`OPERATOR_MATCH_S` at most (discovery runs in DDS's own
        threads; one reader is not enough: the session's own watch of the topic matched first on a busy
        machine, and a client's e-stop then reached it and no node). A volatile writer's
        sample reaches only the readers it has matched: a client that publishes the moment the URL is
        out would otherwise lose its e-stop to discovery still under way (measured in a real-time
        session: published 31 ms after the URL, heard by no node). Where no reader is yet (a view
        started before its graph), it goes on, and says so."""
        deadline = time.monotonic() + OPERATOR_MATCH_S
        waiting = threading.Event()
        while (alone := [t for t, (_, _, pub) in self._operator.items()
                         if not 0 < self.count_subscribers(pub.topic_name) <= pub.get_subscription_count()]) \
                and time.monotonic() < deadline:
            waiting.wait(0.02)
        if alone:
            self.get_logger().info(f"no reader of {', '.join(sorted(alone))} yet: a client's message there reaches "
                                   f"no one until one subscribes (counted as unheard)")

    def _resolved(self, name: str) -> str | None:
        try:
            return self.resolve_topic_name(name)
        except Exception:           # rclpy's own error types for a name that is not one
            return None

    def _refusal(self, topic: str | None, channel) -> str | None:
        """Why a client's channel on ``topic`` (resolved; None: not a name) is refused (None: it is an
        operator topic here, with its type, in an encoding of ours)."""
        if topic is None:
            return "not a topic name"
        if topic not in self._operator:
            return f"clients may publish only to {', '.join(sorted(self._operator))}"
        if _full_type(channel.schema_name) != self._operator[topic][0]:
            return f"its type is {self._operator[topic][0]}, not {channel.schema_name or 'none'}"
        if channel.encoding not in PUBLISH_ENCODINGS:
            return f"encoding {channel.encoding!r}: it takes {' or '.join(PUBLISH_ENCODINGS)}"
        return None

    def client_advertised(self, client_id: int, channel) -> None:
        """A client's channel: taken if it is an operator topic here, else refused (said, counted)."""
        resolved = self._resolved(channel.topic)
        why = self._refusal(resolved, channel)
        topic = resolved or channel.topic
        with self._lock:
            self._client_channels[(client_id, channel.id)] = (topic, None if why else channel.encoding)
            if why:
                self.refused_channels[topic] = self.refused_channels.get(topic, 0) + 1
        if why:
            self.get_logger().warning(f"refused client {client_id}'s channel {topic} ({channel.schema_name or 'no type'}, "
                                      f"{channel.encoding}): {why}; nothing of it is published")
            self._server.publish_status(f"live view: {topic} refused: {why}", foxglove.StatusLevel.Warning)
        else:
            self.get_logger().info(f"client {client_id} publishes on {topic} ({channel.encoding})")

    def client_unadvertised(self, client_id: int, channel_id: int) -> None:
        with self._lock:
            self._client_channels.pop((client_id, channel_id), None)

    def client_message(self, client_id: int, channel_id: int, data: bytes) -> None:
        """A client's message: published on its operator topic once it decodes to the topic's type."""
        with self._lock:
            topic, encoding = self._client_channels.get((client_id, channel_id), (None, None))
            if topic is not None and encoding is None:
                self.refused_messages[topic] = self.refused_messages.get(topic, 0) + 1
        if encoding is None:        # refused, or unknown (the SDK answers the client itself)
            return
        _, cls, pub = self._operator[topic]
        try:
            msg = _from_json(cls, json.loads(bytes(data))) if encoding == "json" else deserialize_message(bytes(data), cls)
        except Exception as e:      # a client's bytes: malformed JSON, a bad field, CDR that rmw refuses
            with self._lock:
                first = topic not in self.undecodable
                self.undecodable[topic] = self.undecodable.get(topic, 0) + 1
            if first:
                self.get_logger().warning(f"a client's message on {topic} is not a {cls.__name__} ({encoding}): {e}; "
                                          f"not published (the next ones are counted)")
            return
        # its readers but the view's own subscription (it serves every topic with a publisher, its own too)
        heard = pub.get_subscription_count() > (1 if topic in self._subs else 0)
        pub.publish(msg)
        with self._lock:
            self.published[topic] = self.published.get(topic, 0) + 1
            first_unheard = not heard and topic not in self.unheard
            if not heard:
                self.unheard[topic] = self.unheard.get(topic, 0) + 1
        if first_unheard:
            self.get_logger().warning(f"a client's message on {topic} reached no reader (none matched yet; the next "
                                      f"ones are counted)")
            self._server.publish_status(f"live view: {topic} has no reader: not delivered", foxglove.StatusLevel.Warning)

    def _counts(self) -> str:
        said = (f"sent {sum(self.sent.values())} messages to the server, thinned {sum(self.thinned.values())} "
                f"(max_rate), {sum(self.before_clock.values())} before the clock had a time")
        if self._front.refused:
            said += f"; refused {self._front.refused} client handshake(s) (subprotocol)"
        if self._operator:
            with self._lock:
                said += (f"; from clients: published {dict(sorted(self.published.items()))} (unheard "
                         f"{sum(self.unheard.values())}), refused channels "
                         f"{dict(sorted(self.refused_channels.items()))} ({sum(self.refused_messages.values())} "
                         f"messages on them), undecodable {sum(self.undecodable.values())}")
        return said

    def destroy_node(self):
        self._front.stop()
        self._server.stop()
        if self.context.ok():       # after SIGTERM the context is down: the counts go to stdout alone
            self.get_logger().info(f"live view stopped: {self._counts()}")
        else:
            print(f"live view stopped: {self._counts()}", flush=True)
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
        server, front = start_server(name=f"rehab bag {Path(path).name}", host=host, port=port,
                                     capabilities=[foxglove.Capability.Time], supported_encodings=["cdr"],
                                     server_listener=FirstViewer(), context=fox, say=say)
    except ValueError as e:
        raise ValueError(f"the bag view {e}") from None
    try:
        channels = {cid: foxglove.Channel(ch.topic, message_encoding=ch.message_encoding, context=fox,
                                          schema=foxglove.Schema(name=schemas[ch.schema_id].name,
                                                                 encoding=schemas[ch.schema_id].encoding,
                                                                 data=schemas[ch.schema_id].data))
                    for cid, ch in chans.items() if ch.schema_id in schemas}
        url = f"ws://{host}:{front.port}"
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
        front.stop()
        server.stop()


def main(args=None) -> int:
    return runner.run([LiveViewNode], args)


if __name__ == "__main__":
    raise SystemExit(main())
