"""``ring_bench``: the graph's message pattern with empty callbacks, the middleware ceiling for
``./rehab perf graph``.

Same topics, types, QoS, publishers and per-tick messages as the real graph (plant → observer →
controller → plant, plus the patient), but no model, no validation, no control law: what is left is
the cost of rclpy and DDS. Node names: ``ring_plant``, ``ring_observer``, ``ring_controller``,
``ring_patient``; run several in one process with ``--nodes plant,patient``. The plant prints one
JSON line ``{"ring_steps": N, "seconds": S, "steps_per_s": R}`` when done.
"""
from __future__ import annotations

import json

from geometry_msgs.msg import WrenchStamped
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rehab_interfaces.msg import StiffnessStamped
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import JointState

from aan_core.metrics import nearest_rank
from aan_core.params import Param
from rehab_runtime import msgs, rosparams, runner, topics

NAMES = ["joint1", "joint2"]

# the ring's own parameters (the graph's come from rehab_runtime.settings)
STEPS = Param("steps", "int", 2000, "", "Ticks to run (one tick = one plant step)", ("ring",), lo=1, hi=10**8)
TIMEOUT = Param("timeout", "double", 300.0, "s", "Steady-clock time to be done in, from start-up", ("ring",),
                lo=1.0, hi=1e6)
RATE = Param("rate", "double", 0.0, "Hz",
             "0: lockstep (a step as soon as the step's inputs are in); > 0: real time, the plant steps on a "
             "steady-clock timer at this rate and counts the steps whose command was not in by the next (after "
             "the first tenth: start-up)",
             ("ring",), lo=0.0, hi=10000.0)
STATE_SUBSCRIBERS = Param("state_subscribers", "int", 3, "",
                          "Start once joint_states has this many subscriptions (3; 4 with the sink)", ("ring",),
                          lo=1, hi=100)


def _state(n: int, dt_ns: int = 1_000_000) -> JointState:
    m = JointState(name=NAMES, position=[0.0, 0.0], velocity=[0.0, 0.0], effort=[0.0, 0.0])
    m.header.stamp = msgs.stamp_of(n * dt_ns)
    return m


def _tick(stamp, dt_ns: int = 1_000_000) -> int:
    return msgs.ns_of(stamp) // dt_ns


class RingNode(Node):
    """Declares ``steps`` and ``timeout``; ``done`` once its part of the last step is sent; settles
    on acks; gives up (exit 1) if not done within ``timeout`` (a ring left behind by a killed
    benchmark must not wait forever; it also keeps its domain locked while it lives)."""

    linger_s = 5.0

    def __init__(self, name: str, **kwargs):
        super().__init__(name, **kwargs)
        v = rosparams.declare(self, (STEPS, TIMEOUT))
        self.steps = v["steps"]
        timeout = v["timeout"]
        self.done = False
        self.error = None
        self.q = topics.GRAPH_QOS
        self._give_up = self.create_timer(timeout, self._expire, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _expire(self):
        self._give_up.cancel()
        if not self.done:
            self.error = "not done within the ring's timeout"
            self.get_logger().error(self.error)

    def unsettled(self) -> list:
        return runner.unacknowledged(self)

    def settled(self) -> bool:
        return bool(self.done or self.error) and not self.unsettled()


class RingPlant(RingNode):
    def __init__(self, **kwargs):
        super().__init__("ring_plant", **kwargs)
        v = rosparams.declare(self, (STATE_SUBSCRIBERS, RATE))
        self.state_subscribers, self.rate = v["state_subscribers"], v["rate"]
        self.missed = 0
        self.latency_ns: list = []
        self._sent_ns = None              # real time: steady ns when tick self.n was published
        self._answered = False            # real time: tick self.n's command is in
        self.pub_clock = self.create_publisher(ClockMsg, topics.CLOCK, topics.CLOCK_QOS)
        self.pub_state = self.create_publisher(JointState, topics.JOINT_STATES, self.q)
        self.pub_inter = self.create_publisher(JointState, topics.INTERACTION, self.q)
        self.pub_wrench = self.create_publisher(WrenchStamped, topics.HANDLE_WRENCH, self.q)
        for t, typ in ((topics.COMMAND, JointState), (topics.PATIENT_TORQUE, JointState),
                       (topics.PATIENT_WRENCH, WrenchStamped)):
            self.create_subscription(typ, t, lambda m, t=t: self.on_input(t, m), self.q)
        self.n = -1
        self.have: set = set()
        self.steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.t0 = None
        self._start = self.create_timer(0.02, self.try_start, clock=self.steady)

    def try_start(self):
        if (self.count_subscribers(topics.JOINT_STATES) < self.state_subscribers
                or any(self.count_publishers(t) == 0 for t in (topics.COMMAND, topics.PATIENT_TORQUE,
                                                                topics.PATIENT_WRENCH))):
            return
        self.start()

    def start(self):
        self._start.cancel()
        self.t0 = self.steady.now().nanoseconds
        self.publish_tick(0)
        if self.rate > 0:
            self._timer = self.create_timer(1.0 / self.rate, self.realtime_step, clock=self.steady)

    def publish_tick(self, n):
        self.n = n
        s = _state(n)
        self.pub_state.publish(s)          # the graph's plant's order: state first
        self.pub_clock.publish(ClockMsg(clock=s.header.stamp))
        self._sent_ns, self._answered = self.steady.now().nanoseconds, False

    def realtime_step(self):
        if self.done:
            return
        warm = self.n >= self.steps // 10          # the first tenth is start-up (as the graph's rest before a trial)
        self.missed += warm and not self._answered
        s = _state(self.n)
        self.pub_wrench.publish(WrenchStamped(header=s.header))
        self.pub_inter.publish(s)
        if self.n + 1 >= self.steps:
            self._timer.cancel()
            self.report()
        else:
            self.publish_tick(self.n + 1)

    def report(self):
        secs = (self.steady.now().nanoseconds - self.t0) / 1e9
        out = {"ring_steps": self.steps, "seconds": secs, "steps_per_s": self.steps / secs}
        if self.rate > 0:
            lat = sorted(self.latency_ns)
            pick = lambda q: None if not lat else nearest_rank(lat, q) / 1e6  # noqa: E731
            counted = self.steps - self.steps // 10
            out |= {"rate_hz": self.rate, "missed": self.missed, "missed_fraction": self.missed / counted,
                    "latency_ms_p50": pick(0.5), "latency_ms_p99": pick(0.99)}
        print(json.dumps(out), flush=True)
        self.done = True

    def on_input(self, topic, msg):
        if _tick(msg.header.stamp) != self.n or self.done:
            return
        if self.rate > 0:
            if topic == topics.COMMAND and not self._answered:
                self._answered = True
                if self.n >= self.steps // 10:
                    self.latency_ns.append(self.steady.now().nanoseconds - self._sent_ns)
            return
        self.have.add(topic)
        if len(self.have) < 3:
            return
        self.have.clear()
        s = _state(self.n)
        last = self.n + 1 >= self.steps
        if not last:
            self.publish_tick(self.n + 1)
        self.pub_wrench.publish(WrenchStamped(header=s.header))
        self.pub_inter.publish(s)
        if last:
            self.report()


class RingPatient(RingNode):
    def __init__(self, **kwargs):
        super().__init__("ring_patient", **kwargs)
        self.pub_t = self.create_publisher(JointState, topics.PATIENT_TORQUE, self.q)
        self.pub_w = self.create_publisher(WrenchStamped, topics.PATIENT_WRENCH, self.q)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, self.q)

    def on_state(self, m):
        self.pub_w.publish(WrenchStamped(header=m.header))
        self.pub_t.publish(m)
        self.done = _tick(m.header.stamp) + 1 >= self.steps


class RingObserver(RingNode):
    def __init__(self, **kwargs):
        super().__init__("ring_observer", **kwargs)
        self.pub = self.create_publisher(JointState, topics.ESTIMATE, self.q)
        self.create_subscription(JointState, topics.JOINT_STATES, self.on_state, self.q)

    def on_state(self, m):
        self.pub.publish(m)
        self.done = _tick(m.header.stamp) + 1 >= self.steps


class RingController(RingNode):
    def __init__(self, **kwargs):
        super().__init__("ring_controller", **kwargs)
        self.rate = rosparams.declare(self, (RATE,))["rate"]      # real time: answer each state at once
        self.pub_cmd = self.create_publisher(JointState, topics.COMMAND, self.q)
        self.pub_K = self.create_publisher(StiffnessStamped, topics.STIFFNESS, self.q)
        self.states: set = set()
        self.estimates: set = set()
        self.create_subscription(JointState, topics.JOINT_STATES, lambda m: self.on(self.states, m), self.q)
        self.create_subscription(JointState, topics.ESTIMATE, lambda m: self.on(self.estimates, m), self.q)
        self.create_subscription(JointState, topics.INTERACTION, lambda m: None, self.q)

    def on(self, box, m):
        n = _tick(m.header.stamp)
        box.add(n)
        if self.rate > 0 and box is self.states:        # real time: the latest estimate, not tick n's
            self.estimates.add(n)
        if n in self.states and n in self.estimates:
            self.states.discard(n)
            self.estimates.discard(n)
            self.pub_cmd.publish(m)
            self.pub_K.publish(StiffnessStamped(header=m.header, k=[1.0, 0.0, 0.0, 1.0]))
            self.done = n + 1 >= self.steps


class RingSink(RingNode):
    """A recorder's DDS load without its work: serialized subscriptions to every graph topic, empty
    callbacks (the middleware ceiling of recording)."""

    def __init__(self, **kwargs):
        super().__init__("ring_sink", **kwargs)
        self.states = 0
        for rel, type_name in topics.GRAPH_TOPICS.items():
            cb = self.on_state if rel == topics.JOINT_STATES else (lambda data: None)
            self.create_subscription(msgs.message_class(type_name), rel, cb, topics.qos_of(rel), raw=True)

    def on_state(self, data):
        self.states += 1
        self.done = self.states >= self.steps


RING = {"plant": RingPlant, "observer": RingObserver, "controller": RingController, "patient": RingPatient,
        "sink": RingSink}


def _lookup(name: str):
    if name not in RING:
        raise ValueError(f"unknown ring node {name!r}; known: {', '.join(RING)}")
    return RING[name]


def main(args=None) -> int:
    return runner.run_composed("ring_bench", __doc__.split("\n\n")[0], _lookup, "plant,observer,controller,patient",
                               args)


if __name__ == "__main__":
    raise SystemExit(main())
