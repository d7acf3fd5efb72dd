"""Protocols of blocks: a study as a sequence of blocks, each a number of trials under one condition, and
the study run on the batch engine with its outcomes.

Conditions (:data:`CONDITIONS`):

- ``baseline``: unassisted, before any training;
- ``training``: under the controller being compared;
- ``probe``: unassisted catch trials;
- ``retention``: unassisted, after a rest of ``rest`` s (required, > 0).

*Unassisted* (:data:`UNASSISTED`) is the robot doing only what the task makes the robot's: it carries the
limb's weight, ``τ_c = G(q)`` (``controller.law: fixed`` with ``K = 0`` and ``controller.feedforward:
gravity``: eq. 3 with gravity alone as feed-forward, ``τ_c = −K s + G(q)``, at ``K = 0``), with the
controller's safety (velocity fault hold, command limits) as in every trial. No stiffness, no reference
motion, no learnt assistance.

One patient (:class:`virtual_patient.PatientModel`) runs the whole study: what a block taught it is
what the next block starts with, so a patient arrives at training with what the baseline taught it.
The training controller is one object for the study: its memory (an error-based law's ``F_i(t)``, the
proposed law's ``K(t − T)``) carries from one training block to the next and never sees an unassisted
trial. Any block may have a ``rest`` (s) before it: the patient's learned effort decays by its
retention over the trial intervals that rest spans (:func:`virtual_patient.forget`), and fatigue
recovers (:meth:`virtual_patient.PatientModel.pause`).

A protocol file (YAML)::

    protocol:
      blocks:
        - {condition: baseline, trials: 5}
        - {condition: training, trials: 10}
        - {condition: probe, trials: 3}
        - {condition: retention, trials: 3, rest: 60.0}

A block's ``name`` defaults to its condition (names must differ: give repeated conditions names).
:func:`training_only` is the benchmark's study without a protocol: its trials, all under the controller
(the old path, to the bit).
"""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import numpy as np

from . import params as P
from . import safe_yaml
from .batch import SHARED, SideBySide, _check_structure, _observer, _part, _plant, controller, robot_of, slices, summaries_of
from .laws import LawError
from .metrics import TrialSummary
from .offline import patient_model, run_trial
from .ops import ARRAY, broadcast
from .robot_sim import DivergenceError

CONDITIONS = ("baseline", "training", "probe", "retention")
#: the conditions without the controller: the robot carries the limb's weight and nothing else
UNASSISTED_CONDITIONS = ("baseline", "probe", "retention")
#: the controller's parameter changes of an unassisted trial: ``τ_c = G(q)``
UNASSISTED = {"controller.law": "fixed", "fixed.stiffness": (0.0, 0.0, 0.0, 0.0), "controller.feedforward": "gravity"}
#: the patient learners the benchmark offers: ``per_trial`` the model's own (``patient.adaptation.model``);
#: ``per_phase`` the one-state law learnt per phase tick (needs ``patient.adaptation.model: one_state``)
LEARNERS = ("per_trial", "per_phase")
PROTOCOLS = ("study", "dose")


@dataclass(frozen=True)
class Block:
    """``trials`` trials under ``condition`` (:data:`CONDITIONS`), after ``rest`` s away from the task."""

    name: str
    condition: str
    trials: int
    rest: float = 0.0

    @property
    def assisted(self) -> bool:
        return self.condition == "training"


@dataclass(frozen=True)
class Protocol:
    name: str
    blocks: tuple

    @property
    def trials(self) -> int:
        return sum(b.trials for b in self.blocks)

    def trial_blocks(self) -> list[int]:
        """The block index of every trial of the study, in order."""
        return [k for k, b in enumerate(self.blocks) for _ in range(b.trials)]

    def mask(self, condition: str) -> np.ndarray:
        """(trials,) bool: the study's trials under ``condition``."""
        return np.array([self.blocks[k].condition == condition for k in self.trial_blocks()], dtype=bool)

    def to_json(self) -> dict:
        return {"name": self.name, "blocks": [{"name": b.name, "condition": b.condition, "trials": b.trials,
                                               "rest": b.rest} for b in self.blocks]}


def training_only(trials: int) -> Protocol:
    """The study without a protocol: ``trials`` trials under the controller."""
    return Protocol("training-only", (Block("training", "training", int(trials)),))


def protocol_path(name_or_path: str) -> Path:
    p = Path(name_or_path)
    if p.suffix in (".yaml", ".yml") or p.exists():
        return p
    path = resources.files("aan_core") / "protocols" / f"{name_or_path}.yaml"
    if not path.is_file():
        raise ValueError(f"no protocol named {name_or_path!r}; protocols: {', '.join(PROTOCOLS)} (or a path)")
    return Path(str(path))


def load_protocol(name_or_path: str) -> Protocol:
    """A protocol (a shipped name, :data:`PROTOCOLS`, or a file); ValueError in one line naming the file
    and the entry for anything else."""
    path = protocol_path(name_or_path)
    where = str(name_or_path)
    try:
        doc = safe_yaml.load(path.read_text(), where)
    except OSError as e:
        raise ValueError(f"protocol {where}: {' '.join(str(e).split())[:300]}") from None
    if not isinstance(doc, dict) or set(doc) != {"protocol"} or not isinstance(doc["protocol"], dict):
        raise ValueError(f"protocol {where}: expected one top-level key 'protocol' holding 'blocks'")
    body = doc["protocol"]
    if set(body) - {"blocks"}:
        raise ValueError(f"protocol {where}: unknown key(s) {', '.join(sorted(map(str, set(body) - {'blocks'})))} "
                         f"(expected blocks)")
    blocks = body.get("blocks")
    if not isinstance(blocks, list) or not blocks:
        raise ValueError(f"protocol {where}: 'blocks' must be a non-empty list of "
                         f"{{condition: C, trials: N[, rest: S][, name: NAME]}}")
    out = []
    for k, b in enumerate(blocks, 1):
        at = f"protocol {where}: block {k}"
        if not isinstance(b, dict) or set(b) - {"name", "condition", "trials", "rest"} or "condition" not in b:
            raise ValueError(f"{at}: expected {{condition: C, trials: N[, rest: S][, name: NAME]}}, got {str(b)[:80]!r}")
        cond = b["condition"]
        if cond not in CONDITIONS:
            raise ValueError(f"{at}: condition {str(cond)[:40]!r} is not one of {', '.join(CONDITIONS)}")
        name = b.get("name", cond)
        if not isinstance(name, str) or not name:
            raise ValueError(f"{at}: name must be a non-empty string, got {str(name)[:40]!r}")
        n = b.get("trials")
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"{at} ({name}): trials must be an integer >= 1, got {str(n)[:40]!r}")
        rest = b.get("rest", 0.0)
        if isinstance(rest, bool) or not isinstance(rest, (int, float)) or not math.isfinite(rest) or rest < 0:
            raise ValueError(f"{at} ({name}): rest must be a finite number of seconds >= 0, got {str(rest)[:40]!r}")
        if cond == "retention" and not rest > 0:
            raise ValueError(f"{at} ({name}): a retention block needs its rest before it (rest: S, S > 0 s)")
        if any(o.name == name for o in out):
            raise ValueError(f"{at}: name {name!r} is given to an earlier block (name repeated conditions)")
        out.append(Block(name, cond, n, float(rest)))
    if not any(b.assisted for b in out):
        raise ValueError(f"protocol {where}: no training block (the controllers would not be run)")
    proto = Protocol(path.stem, tuple(out))
    try:
        P.BY_NAME["trials"].validate(proto.trials)
    except ValueError as e:
        raise ValueError(f"protocol {where}: its {proto.trials} trials: {e}") from None
    return proto


def run_study(assisted: list, unassisted: list, protocol: Protocol, learner: str = "per_trial"):
    """The study ``protocol`` for a batch of patients on the batch engine (one structure, :mod:`batch`):
    ``assisted`` the patients' scenarios under the controller, ``unassisted`` the same patients under
    :data:`UNASSISTED` (both with ``trials`` = the protocol's), the observer on (as the benchmark runs it).
    ``learner``: :data:`LEARNERS`.

    Returns ``(trials, patient)``: per patient its list of :class:`metrics.TrialSummary` (the study's trials
    in order), and ``patient``, the patient's own state per trial, each (B, trials): ``learned_effort``, the
    learned effort each trial starts with (:attr:`virtual_patient.PatientModel.effort`, N·m),
    ``capacity``, the residual capacity it starts with (``1 − M_F``), and ``capped``, the share of its
    states whose voluntary torque the capacity's cap bound (:attr:`virtual_patient.PatientModel.capped`).
    """
    return run_studies([assisted], unassisted, protocol, learner)[0]


def run_studies(groups: list[list], unassisted: list, protocol: Protocol, learner: str = "per_trial",
                names: list[str] | None = None) -> list:
    """:func:`run_study` of several controllers on the same patients at once: ``groups[g]`` the patients'
    scenarios under controller ``g`` (each group one structure; across groups the structural keys outside
    the controller equal, :data:`batch.SHARED`), ``unassisted`` the patients under :data:`UNASSISTED`.
    The plant, the patients and the observer of every group are one batch, stepped once a tick
    (:class:`batch.SideBySide`): each group's result is the one it has alone, at a fraction of the time.
    ``names``: the groups' names, for a diverging plant's error. Returns ``[(trials, patient)]`` per group."""
    if learner not in LEARNERS:
        raise ValueError(f"learner {learner!r} is not one of {', '.join(LEARNERS)}")
    every = [sc for g in groups for sc in g]
    sizes = [len(g) for g in groups]
    for g in groups:
        _check_structure(g)
    _check_structure(unassisted)
    _check_structure(every + list(unassisted), SHARED)
    if any(len(g) != len(unassisted) for g in groups):
        raise ValueError("every group needs the unassisted scenarios' patients: one each")
    base, B = every[0], len(every)
    robot, plant, pat = _plant(every)
    if learner == "per_phase":
        if pat.adaptation_model != "one_state":
            raise ValueError(f"learner per_phase learns the one-state law per phase: it needs "
                             f"patient.adaptation.model one_state, not {pat.adaptation_model!r}")
        pat.adaptation_model = "per_phase"
    trained = SideBySide([controller(g, robot_of(g), True) for g in groups], sizes)
    free = controller(list(unassisted) * len(groups), robot, True)
    obs = _observer(every, robot)
    obs.reset(plant.q, plant.dq, (0.0 * plant.q[0], 0.0 * plant.q[0]))
    patient = patient_model(base, pat, plant, ARRAY)
    summaries, i = [], 0
    own = {k: [] for k in PATIENT_STATE}
    for block in protocol.blocks:
        if block.rest > 0:
            patient.pause(block.rest)
        for _ in range(block.trials):
            own["learned_effort"].append(broadcast(patient.effort, B))
            own["capacity"].append(broadcast(patient.capacity, B))
            try:
                summary, _ = run_trial(base, i, plant, trained if block.assisted else free, obs, patient, pat, ARRAY)
            except DivergenceError as e:
                raise _diverged(e, plant, groups, names) from None
            except LawError as e:       # the free controller's run r is group r // n's run r % n
                if block.assisted or e.run is None:
                    raise
                g, r = divmod(e.run, len(unassisted))
                text = e.args[0].replace(f"(run {e.run} of the batch)", f"(run {r} of the batch)")
                raise LawError(text, r, group=g) from None
            own["capped"].append(broadcast(patient.capped, B))
            summaries.append(summary if block.assisted else _split(summary, sizes))
            patient.end_trial()
            i += 1
    state = {k: np.stack(v, axis=1) for k, v in own.items()}
    return [(summaries_of([t[g] for t in summaries], n), {k: v[s] for k, v in state.items()})
            for g, (n, s) in enumerate(zip(sizes, slices(sizes)))]


def _split(summary, sizes: list[int]) -> list:
    """One controller's trial summary of the whole side-by-side batch, as each group's."""
    return [TrialSummary(**{f.name: _part(getattr(summary, f.name), s) for f in dataclasses.fields(summary)})
            for s in slices(sizes)]


def _diverged(e: DivergenceError, plant, groups: list[list], names) -> DivergenceError:
    """A side-by-side batch's divergence named by its first run whose state is not finite: its scenario
    and its group's name."""
    bad = ~np.isfinite(np.asarray(plant.q[0]) + plant.q[1] + plant.dq[0] + plant.dq[1])
    if not bad.any():
        return e
    r = int(np.flatnonzero(bad)[0])
    for g, grp in enumerate(groups):
        if r < len(grp):
            who = grp[r].name + (f" under {names[g]}" if names else "")
            return DivergenceError(who + ":" + str(e).split(":", 1)[1])
        r -= len(grp)
    return e


#: the patient's own state per trial of a study (:func:`run_study`), known exactly in simulation
PATIENT_STATE = {"learned_effort": ("learned effort", "N·m"), "capacity": ("residual capacity", ""),
                 "capped": ("share of states at the capacity's cap", "")}


#: outcome → (label, unit): per patient, from a study's trials (:func:`outcomes`)
OUTCOMES = {
    "baseline_error": ("baseline error", "rad"), "training_error": ("in-training error", "rad"),
    "probe_error": ("probe error", "rad"), "retention_error": ("retention error", "rad"),
    "probe_gain": ("baseline − probe", "rad"), "retention_gain": ("baseline − retention", "rad"),
    "effort_first": ("effort, 1st training trial", "N·m"), "effort_last": ("effort, last training trial", "N·m"),
    "effort_change": ("effort change in training", "N·m"),
    "capacity_last": ("capacity, last training trial", ""), "capped_training": ("at the capacity's cap in training", ""),
}


def outcomes(rms_error: np.ndarray, own: dict, protocol: Protocol) -> dict:
    """Per patient ((P,) arrays, NaN where the protocol has no such block): the mean RMS error (rad) over
    each condition's trials; the learning outcome, baseline error less probe error and less retention error
    (rad; > 0: the patient does better unassisted than before training); the learned effort (N·m) the first
    and the last training trial start with, and its change (last − first; < 0: slacking); the residual
    capacity (``1 − M_F``) the last training trial starts with, and the share of the training trials'
    states whose voluntary torque the capacity's cap bound. ``rms_error``: (P, trials) of the study; ``own``:
    the patient's state per trial (:data:`PATIENT_STATE`, each (P, trials))."""
    out = {}
    with np.errstate(all="ignore"):
        for cond in CONDITIONS:
            m = protocol.mask(cond)
            out[f"{cond}_error"] = (np.nanmean(rms_error[:, m], axis=1) if m.any()
                                    else np.full(len(rms_error), np.nan))
    out["probe_gain"] = out["baseline_error"] - out["probe_error"]
    out["retention_gain"] = out["baseline_error"] - out["retention_error"]
    train = np.flatnonzero(protocol.mask("training"))
    effort = own["learned_effort"]
    out["effort_first"], out["effort_last"] = effort[:, train[0]], effort[:, train[-1]]
    out["effort_change"] = out["effort_last"] - out["effort_first"]
    out["capacity_last"] = own["capacity"][:, train[-1]]
    out["capped_training"] = np.mean(own["capped"][:, train], axis=1)
    return out


def ranking(means: dict) -> list[str]:
    """Controller names from the lowest to the highest of ``means`` (name → value; NaN last)."""
    return sorted(means, key=lambda c: (not math.isfinite(means[c]), means[c]))
