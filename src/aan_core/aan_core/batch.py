"""Batched offline runs: many scenarios of one structure stepped together, numpy arrays of shape (B,).

The same tick loop and the same equations as a single run (:func:`offline.run_trials` with
:data:`ops.ARRAY`); only numeric parameters may differ between the runs of one batch (gains, w, τ*,
torques, robot parameters, initial states); the structural ones (``Param.structural`` in
:mod:`params`) must be equal. A sweep splits larger sets into batches.
"""
from __future__ import annotations

import dataclasses
import itertools
import sys
from types import SimpleNamespace

import numpy as np

from . import params as P
from .controller import AANController, needs_observer
from .laws import LawError
from .metrics import TrialSummary
from .observer import DiscreteObserver, ForceObserver
from .offline import Result, run_trials, simulate
from .ops import ARRAY, broadcast
from .robot_sim import RobotSim
from .robot import link_constants
from .scenario import Scenario

# Parameters that set a batch's shape or code path: equal across the runs of one batch.
STRUCTURAL = tuple(p.name for p in P.PARAMS if p.structural)
# ... and those of them outside the controller: equal across controllers run side by side (:class:`SideBySide`)
SHARED = tuple(p.name for p in P.PARAMS if p.structural and set(p.nodes) != {P.CONTROLLER})


def _stack(values, what):
    first = values[0]
    if all(v == first for v in values[1:]):
        return first
    if dataclasses.is_dataclass(first):          # a law's own parameters (ControllerParams.law_params)
        return _stack_obj(values, what)
    if isinstance(first, tuple):
        return tuple(_stack([v[c] for v in values], what) for c in range(len(first)))
    if isinstance(first, str):
        raise ValueError(f"{what}: runs of one batch must share it")
    return np.asarray(values, dtype=float)


def _stack_obj(objs, what):
    """A namespace whose numeric fields are (B,) arrays where the runs differ."""
    names = [f.name for f in dataclasses.fields(objs[0])]
    return SimpleNamespace(**{n: _stack([getattr(o, n) for o in objs], f"{what}.{n}") for n in names})


def simulate_batch(scenarios: list[Scenario], progress=None, observer: bool = False) -> list[Result]:
    """Run ``scenarios`` (one structure) together; returns one :class:`offline.Result` each.
    ``observer``: run the force observer even where the controller does not need it (its error is then
    a metric of every trial)."""
    if not scenarios:
        return []
    base, B = scenarios[0], len(scenarios)
    _check_structure(scenarios)
    robot, plant, pat = _plant(scenarios)
    observer = observer or needs_observer(base)
    ctl = controller(scenarios, robot, observer)
    obs = _observer(scenarios, robot) if observer else None
    summaries, saturated = run_trials(base, plant, ctl, obs, pat, ARRAY, progress=progress)
    saturated = broadcast(saturated, B)
    return [Result(sc, trials, saturated_steps=int(saturated[b]))
            for b, (sc, trials) in enumerate(zip(scenarios, summaries_of(summaries, B)))]


def _plant(scenarios: list[Scenario]):
    """The batch's robot (a namespace of (B,) arrays), its plant and its patients' parameters (a namespace)."""
    base, B = scenarios[0], len(scenarios)
    robot = robot_of(scenarios)
    pat = _stack_obj([s.patient for s in scenarios], "patient")
    q0 = tuple(broadcast([s.initial_state[0][c] for s in scenarios], B) for c in range(2))
    dq0 = tuple(broadcast([s.initial_state[1][c] for s in scenarios], B) for c in range(2))
    limit = broadcast([s["limits.torque"] for s in scenarios], B)
    return robot, RobotSim(robot, q0, dq0, base.dt, limit, ARRAY), pat


def robot_of(scenarios: list[Scenario]):
    """The runs' robot parameters, a namespace of (B,) arrays."""
    robot = _stack_obj([s.robot for s in scenarios], "robot")
    for n in ("m1", "m2", "l1", "l2", "lc1", "lc2", "J1", "J2", "g"):
        setattr(robot, n, broadcast(getattr(robot, n), len(scenarios)))
    return robot


def controller(scenarios: list[Scenario], robot, estimates: bool) -> AANController:
    """The batch's controller: each run's controller parameters stacked, on the batch's ``robot``."""
    cfg = _stack_obj([s.controller for s in scenarios], "controller")
    ref = _stack_obj([s.reference for s in scenarios], "reference")
    ref.at = dataclasses.replace(scenarios[0].reference).__class__.at.__get__(ref)
    return AANController(scenarios[0], ARRAY, robot=robot, cfg=cfg, reference=ref, batch=len(scenarios),
                         estimates=estimates)


class SideBySide:
    """Several controllers, each commanding its own slice of one batch of plants: controller ``g`` the
    runs ``slices[g]``. The tick loop (:func:`offline.run_trial`) sees one controller, so the plant, the
    patients and the observer are stepped once for all of them (their per-tick cost is numpy's per call,
    not per run). Every array is elementwise over the batch: a controller's slice gives the floats it
    gives alone. ``finish_trial`` returns each controller's summary, in order. A law's error
    (:class:`laws.LawError`) keeps its run in its controller's slice and gains ``group`` (g).
    ``command`` returns the joined commands and None for K and s: the tick loop reads those only for a
    trace, which a study does not keep (joining them every tick was a quarter of this class's cost)."""

    def __init__(self, controllers: list[AANController], sizes: list[int]):
        self.controllers = controllers
        self.slices = slices(sizes)

    def command(self, j: int, q, dq, tau_hat=(0.0, 0.0)):
        outs = [self._call(g, "command", j, _part(q, s), _part(dq, s), _part(tau_hat, s))
                for g, s in enumerate(self.slices)]
        return _joined([o[0] for o in outs], self.slices), None, None

    def observe_interaction(self, j: int, tau_i):
        for g, s in enumerate(self.slices):
            self._call(g, "observe_interaction", j, _part(tau_i, s))

    def finish_trial(self) -> list[TrialSummary]:
        return [self._call(g, "finish_trial") for g in range(len(self.controllers))]

    def _call(self, g: int, what: str, *args):
        try:
            return getattr(self.controllers[g], what)(*args)
        except LawError as e:
            raise LawError(e.args[0], e.run, group=g) from None


def slices(sizes: list[int]) -> list[slice]:
    """The runs of consecutive groups of ``sizes`` runs in one batch."""
    edges = np.cumsum([0, *sizes])
    return [slice(int(a), int(b)) for a, b in zip(edges, edges[1:])]


def _part(x, s: slice):
    """Slice ``s`` of a batch's value: a (B,) array's runs, each joint's of a tuple; a float as it is."""
    if type(x) is tuple:
        return tuple(v[s] if type(v) is np.ndarray and v.ndim else _part(v, s) for v in x)
    return x[s] if isinstance(x, np.ndarray) and x.ndim >= 1 else x


def _joined(parts: list, where: list[slice]):
    """The controllers' values side by side as one batch's float array: tuples joined per entry, a float
    filling its slice's runs (one assignment a part: this runs every tick)."""
    if isinstance(parts[0], tuple):
        return tuple(_joined([p[k] for p in parts], where) for k in range(len(parts[0])))
    out = np.empty(where[-1].stop)
    for p, s in zip(parts, where):
        out[s] = p
    return out


def _observer(scenarios: list[Scenario], robot) -> ForceObserver:
    discs = [DiscreteObserver.design(s.observer, s.dt) for s in scenarios]
    disc = SimpleNamespace(Phi=_stack([d.Phi for d in discs], "observer.Phi"),
                           Gamma=_stack([d.Gamma for d in discs], "observer.Gamma"))
    disc.step = DiscreteObserver.step.__get__(disc)
    return ForceObserver(link_constants(robot), None, scenarios[0].dt, ARRAY, disc=disc)


def _check_structure(scenarios: list[Scenario], keys=STRUCTURAL) -> None:
    base = scenarios[0]
    if base["patient.profile"] == "replay":
        raise ValueError("patient.profile replay is not vectorised: run such scenarios one at a time "
                         "(sweep does)")
    for key in keys:
        for sc in scenarios[1:]:
            if sc[key] != base[key]:
                raise ValueError(f"parameter {key!r} differs between runs ({base[key]!r} vs {sc[key]!r}); "
                                 f"runs of one batch must share {', '.join(keys)}")


def summaries_of(summaries, B: int) -> list[list[TrialSummary]]:
    """A batch's per-trial summaries ((B,) fields) as each run's list of float summaries."""
    return [[TrialSummary(**{f.name: _pick(getattr(t, f.name), b) for f in dataclasses.fields(t)})
             for t in summaries] for b in range(B)]


def _pick(x, b):
    if isinstance(x, tuple):
        return tuple(_pick(v, b) for v in x)
    if isinstance(x, np.ndarray) and x.ndim >= 1:
        return x[b].item() if x.ndim == 1 else x[b]
    return x


def grid(base: Scenario, axes: dict[str, list]) -> list[Scenario]:
    """All combinations of ``axes`` (ROS name → values) applied to ``base``; names the runs."""
    keys = list(axes)
    runs = []
    for combo in itertools.product(*(axes[k] for k in keys)):
        sc = base.replace(**{k.replace(".", "__"): v for k, v in zip(keys, combo)})
        label = ",".join(f"{k}={v}" for k, v in zip(keys, combo))
        runs.append(dataclasses.replace(sc, name=f"{base.name}[{label}]"))
    return runs


def sweep(scenarios: list[Scenario], batch_size: int = 1000, stream=sys.stderr) -> list[Result]:
    """Run many scenarios in batches of one structure, printing progress to ``stream``."""
    groups: dict = {}
    for idx, sc in enumerate(scenarios):
        groups.setdefault(tuple(repr(sc[k]) for k in STRUCTURAL), []).append(idx)
    out: list = [None] * len(scenarios)
    done = 0
    for idxs in groups.values():
        for start in range(0, len(idxs), batch_size):
            chunk = idxs[start:start + batch_size]

            def prog(t, n, _c=len(chunk)):
                if stream:
                    print(f"\rsweep: {done}/{len(scenarios)} runs done, batch of {_c}: trial {t}/{n}",
                          end="", file=stream, flush=True)

            runs = [scenarios[i] for i in chunk]
            res = ([simulate(sc) for sc in runs] if runs[0]["patient.profile"] == "replay"
                   else simulate_batch(runs, progress=prog))
            for i, r in zip(chunk, res):
                out[i] = r
            done += len(chunk)
    if stream:
        print(f"\rsweep: {done}/{len(scenarios)} runs done" + " " * 30, file=stream)
    return out
