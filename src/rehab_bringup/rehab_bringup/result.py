"""A session's result, typed: :class:`SessionResult` (one robot's graph) and :class:`RobotsResult`
(several at once); ``to_json()`` gives the JSON summary ``./rehab session --json`` writes, its keys in
their documented order, an optional figure absent when the session has none."""
from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field

from aan_core import params as P


def _as_json(obj, optional: frozenset) -> dict:
    out = {}
    for f in dataclasses.fields(obj):
        value = getattr(obj, f.name)
        if f.name in optional and value is None:
            continue
        out[f.name] = value
    return out


@dataclass
class SessionResult:
    """One graph's session (``./rehab session SCENARIO``)."""
    scenario: str
    namespace: str
    mode: str
    layout: str
    dt: float
    trial_period: float
    changed_from_preset: dict
    domain_id: int
    partition: str | None
    wall_time_s: float
    startup_s: float | None
    run_s: float | None
    session_end: dict
    trials: list
    nodes: dict
    foreign_publishers: dict
    rejected_by_supervisor: dict
    lifecycle: list
    silent_nodes: dict | None = None            # real time
    hosts: dict | None = None                   # --hosts: what crossed the link
    unheard_publishers: dict = field(default_factory=dict)
    unheard_subscribers: dict = field(default_factory=dict)  # {graph topic: subscribers that hear nothing of it}
    impostors: dict = field(default_factory=dict)           # {graph node name: other live nodes named so}
    ghosts: dict = field(default_factory=dict)              # {graph node name: nodes of exited processes named so}
    other_namespaces: dict = field(default_factory=dict)    # {graph topic under no robot's namespace: its publishers}
    service_clients: dict = field(default_factory=dict)     # {graph node's parameter/lifecycle service: other clients}
    changed_between_trials: dict = field(default_factory=dict)  # {trial: {parameter: value}} a therapist set
    trial_periods_s: dict = field(default_factory=dict)     # {trial: s} of the trials that ran other than trial_period
    recorder_drain_s: float | None = None       # recorded
    view: str | None = None                     # --view: its URL, or why none
    view_exit: int | None = None                # --view: the view's exit during the session
    realtime_guard: dict | None = None          # --priority
    bag: str | None = None
    bag_check: dict | None = None
    warnings: list = field(default_factory=list)
    verdict: dict | None = None                 # real time
    logs: str | None = None                     # kept: a failed check or verdict

    OPTIONAL = frozenset(("silent_nodes", "hosts", "recorder_drain_s", "view", "view_exit", "realtime_guard",
                          "bag", "bag_check", "verdict", "logs"))

    def to_json(self) -> dict:
        return _as_json(self, self.OPTIONAL)

    @property
    def checks_passed(self) -> bool:
        """Its bag check and its real-time verdict, where it has them, passed."""
        return (self.bag_check is None or self.bag_check["ok"]) and (self.verdict is None or self.verdict["ok"])

    def held(self) -> dict:
        """``{node: why}`` of the nodes that engaged a protective stop or an e-stop."""
        return {n: d.get("protective_stop_reason") or "e-stop" for n, d in self.nodes.items()
                if d.get("protective_stops") or d.get("e_stops")}


@dataclass
class RobotsResult:
    """Several robots' sessions at once (``./rehab session --robot NAME=SCENARIO ...``)."""
    robots: dict
    errors: dict
    mode: str
    layout: str
    domain_id: int
    partition: str | None
    stopped: str | None = None                  # why every robot was stopped (a signal, the recorder lost)
    recorder_drain_s: float | None = None
    bag: str | None = None
    bag_check: dict | None = None
    realtime_guard: dict | None = None
    logs: str | None = None

    OPTIONAL = frozenset(("stopped", "recorder_drain_s", "bag", "bag_check", "realtime_guard", "logs"))

    def to_json(self) -> dict:
        return _as_json(self, self.OPTIONAL)


def realtime_verdict(sc, res: dict, ns: str = "", priority: int | None = None) -> dict:
    """The verdict of a real-time session on its figures: ``{"ok", "reasons", ...figures}``. It fails
    when the plant missed more than ``graph.max_missed_fraction`` of its trials' deadlines, any
    step of a trial went stale, a protective stop engaged anywhere, or a node fell silent (its
    periodic diagnostics paused for more than ``supervisor.SILENT_S``); ``ns``: the robot's namespace."""
    plant = res["nodes"].get(f"{ns}/{P.ROBOT_SIM}", {})
    limit = sc.values["graph.max_missed_fraction"]
    reasons = []
    frac = plant.get("missed_fraction")
    if frac is None:
        reasons.append("the plant reported no real-time figures")
    elif frac > limit:
        reasons.append(f"{frac:.1%} of the trials' deadlines missed ({plant.get('missed')} of "
                       f"{plant.get('trial_steps')} steps; graph.max_missed_fraction = {limit:.1%})")
    if plant.get("stale_steps"):
        reasons.append(f"{plant['stale_steps']} stale step(s) in the trials (watchdog.command_timeout)")
    stops = {n: d.get("protective_stop_reason") or "engaged" for n, d in res["nodes"].items() if d.get("protective_stops")}
    if stops:
        reasons.append("protective stop: " + "; ".join(f"{n}: {r}" for n, r in stops.items()))
    for n, gap in sorted(res.get("silent_nodes", {}).items()):
        reasons.append(f"{n} was silent for {gap:.1f} s (no periodic diagnostics: its process stalled or stopped)")
    timing = (frac is not None and frac > limit) or plant.get("stale_steps") or res.get("silent_nodes")
    return {"ok": not reasons, "reasons": reasons, "missed_fraction": frac, "max_missed_fraction": limit,
            "stale_steps": plant.get("stale_steps"), "protective_stops": sorted(stops),
            "latency_ms_p99": plant.get("latency_ms_p99"), "remedy": _remedy(sc, priority) if timing else None}


def _remedy(sc, priority: int | None) -> str:
    """What to do about a real-time graph that could not keep its time on this machine."""
    cores = os.cpu_count() or 1
    if priority is None:
        return (f"run it at real-time priority, --priority 80 (SCHED_FIFO; as root or with CAP_SYS_NICE): without "
                f"it the graph's processes share this machine's {cores} core(s) with everything else, and a step of "
                f"dt = {sc.dt * 1e3:g} ms waits its turn behind them")
    return (f"even at --priority {priority} this machine ({cores} core(s)) did not hold dt = {sc.dt * 1e3:g} ms: a "
            f"longer dt, fewer processes (--layout sides or single), or a quieter machine")
