"""What the controller node's two classes share (:class:`ControllerNode`): the stiffness and trial
summary outputs, a therapist's parameters taken between trials, and a trial's summary."""
from __future__ import annotations

from rcl_interfaces.msg import SetParametersResult
from rehab_interfaces.msg import StiffnessStamped, TrialSummary

from aan_core import params as P
from aan_core import scenario
from aan_core.controller import needs_observer
from aan_core.offline import between_trials
from rehab_runtime import topics, typed
from rehab_runtime.base import GraphNode


def between_trial_values(params) -> dict:
    """``{name: value}`` of the therapist's parameters (``params.BETWEEN_TRIALS``) among ``params``."""
    return {p.name: (tuple(p.value) if isinstance(p.value, (list, tuple)) else p.value)
            for p in params if p.name in P.BETWEEN_TRIALS}


class ControllerNode(GraphNode):
    """The controller node, either mode's: :class:`lockstep_controller.LockstepController` or
    :class:`realtime_controller.RealtimeController` (``controller_node.NODE`` picks by ``graph.mode``)."""

    observed_topics = (topics.DIAGNOSTICS, topics.TRIAL_SUMMARY, topics.TRIAL_EVENT)
    #: whether a trial's log line says how many trials the session has (real time: only when it runs them)
    counts_trials = True

    def __init__(self, **kwargs):
        super().__init__(P.CONTROLLER, **kwargs)

    def configure(self):
        self.use_estimate = needs_observer(self.scenario)
        self.summaries: list = []
        self._m_K = StiffnessStamped()
        self.last_K = None             # (k11, k12, k22) of the latest command, N·m/rad
        self.pub_K = self.create_publisher(StiffnessStamped, topics.STIFFNESS, topics.GRAPH_QOS)
        self.pub_summary = self.create_publisher(TrialSummary, topics.TRIAL_SUMMARY, topics.GRAPH_QOS)

    def check_set(self, params) -> SetParametersResult:
        """A therapist's parameter set is checked now against the scenario's own cross-checks (w_1
        within [min, max], ...), not at the next trial's start."""
        mine = between_trial_values(params)
        if not mine:
            return SetParametersResult(successful=True)
        try:
            self.scenario.replace(**(self.pending | mine))
        except (ValueError, scenario.ScenarioError) as e:
            return SetParametersResult(successful=False, reason=str(e))
        return SetParametersResult(successful=True)

    def apply_pending(self) -> dict:
        """At a trial's start: the queued parameters into the core (``offline.between_trials``, as
        ``offline.simulate(changes=)`` applies them); returns them (recorded by trial index)."""
        changed = self.take_pending(self.ctl.trial + 1)
        if changed:
            self.scenario = between_trials(self.scenario, self.ctl, changed)
        return changed

    def publish_stiffness(self, K, stamp) -> None:
        """K(t) ``(k11, k12, k22)`` (N·m/rad) of a command, stamped as the state it answers."""
        self.last_K = K
        self.pub_K.publish(typed.stiffness_msg(K, stamp, out=self._m_K))

    def publish_summary(self, summary: dict, period: float, stamp=None) -> None:
        """Log and publish a trial's summary (``TrialSummary.to_json``; ``period``: its T, s), stamped
        ``stamp`` (lockstep: the trial's last tick, so that a recording is deterministic; default now)."""
        self.summaries.append(summary)
        index = summary["index"]
        e = summary["tracking_error"]
        of = f"/{self.scenario.trials}" if self.counts_trials else ""
        self.get_logger().info(f"trial {index}{of}: w = {summary['w']}, q_e(T) = [{e[0]:.4f}, {e[1]:.4f}] rad")
        self.pub_summary.publish(typed.summary_msg(summary, stamp=stamp or self.get_clock().now().to_msg(),
                                                   law=self.scenario.controller.law, period=period))
