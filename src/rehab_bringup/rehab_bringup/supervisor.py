"""The session's own node: it hears the trial summaries and events, every node's final
diagnostics and the recorder's progress, and tells the session when the graph is done."""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from std_msgs.msg import String

from rehab_runtime import msgs, topics
from rehab_runtime.base import SESSION_COMPLETE


def level_of(level) -> int:
    """A DiagnosticStatus level as an int (rclpy gives ``bytes``)."""
    return int.from_bytes(level, "little") if isinstance(level, (bytes, bytearray)) else int(level)


class SessionSupervisor(Node):
    """``summaries``: the trial summaries (``TrialSummary.to_json`` dicts) in arrival order;
    ``events``: the first arrival of each trial event (steady seconds, values); ``diagnostics``:
    each node's last status values (``message``, ``level`` included); ``recorded``: the recorder's
    per-topic counts. ``kwargs`` go to :class:`rclpy.node.Node` (``context=``)."""

    def __init__(self, *, with_recorder: bool, **kwargs):
        super().__init__("session_supervisor", **kwargs)
        self.summaries: list = []
        self.events: dict = {}
        self.diagnostics: dict = {}
        self.recorded: dict = {}
        self.create_subscription(DiagnosticStatus, topics.TRIAL_SUMMARY, self.summary_callback, topics.GRAPH_QOS)
        self.create_subscription(DiagnosticStatus, topics.TRIAL_EVENT, self.event_callback, topics.GRAPH_QOS)
        self.create_subscription(DiagnosticArray, topics.DIAGNOSTICS, self.diagnostics_callback, topics.GRAPH_QOS)
        if with_recorder:
            self.create_subscription(String, topics.RECORDER_STATUS, self.recorder_callback, 10)

    def summary_callback(self, m: DiagnosticStatus):
        self.summaries.append(msgs.status_values(m)["json"])

    def event_callback(self, m: DiagnosticStatus):
        # first arrival of each kind (start/end of every trial, session_end), on the steady clock
        self.events.setdefault(m.message, (time.monotonic(), msgs.status_values(m)))

    def diagnostics_callback(self, arr: DiagnosticArray):
        # a node's final status (session complete, or its error) is the last it sends
        for st in arr.status:
            self.diagnostics[st.name] = msgs.status_values(st) | {"message": st.message, "level": level_of(st.level)}

    def recorder_callback(self, m: String):
        self.recorded = msgs.recorded_counts(m)

    def final(self, names) -> bool:
        """Every node in ``names`` (fully qualified) has sent its end-of-session diagnostics."""
        return all(self.diagnostics.get(n, {}).get("message") == SESSION_COMPLETE for n in names)
