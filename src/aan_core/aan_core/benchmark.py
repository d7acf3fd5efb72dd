"""The AAN benchmark: controllers compared on the same cohort of virtual patients (:mod:`cohort`).

Every (group of controllers, chunk of patients) is one task: the chunk's scenarios run together on the
batch engine (:func:`batch.simulate_batch`, or with a protocol :func:`protocol.run_studies`, the group's
controllers side by side on one batch of plants; the observer on, so that its error is a metric of every
law) and give per patient and trial the metrics of :data:`METRICS`. In a study there are as few groups as
give every worker a task (:func:`controller_groups`; without one, a controller a task): the plant's, the
patients' and the observer's per-tick cost is numpy's per call, paid once for the group. Tasks run in this process or on Dask
(``dask.distributed``: a LocalCluster, or a scheduler's address); a controller's numbers do not depend
on its group or chunk, so the merged result is the same to the bit.

Each controller is compared with a reference on the same patients (:func:`paired_comparison`, the
statistics of :mod:`stats`), over one or several cohort seeds; a sweep of a controller's main gain gives
the participation-versus-error front (:func:`sweep_variants`, :func:`front`, :func:`match_error`).

``./rehab benchmark COHORT [--controllers ...] [--patients N] [--trials N] [--seed S] [--seeds N] [--json OUT]
[--plot DIR] [--chunk N] [--scheduler local|none|ADDRESS] [--reference NAME] [--sweep NAME[:PARAM]=V1,...]
[--match-error E] [--resamples N] [--export INDEX --out FILE]``.
"""
from __future__ import annotations

import argparse
import hashlib
import importlib.metadata
import json
import math
import os
import platform
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from . import params as P
from . import safe_yaml
from .batch import simulate_batch
from .cohort import COHORTS, Cohort, cohort_path, load_cohort
from .robot import link_constants, potential_energy
from .robot_sim import DivergenceError
from .laws import LAWS, LawError, law_params
from . import protocol as PR
from . import stats as ST
from .scenario import ScenarioError, build

#: The shipped controllers file (``--controllers-file``'s default)
CONTROLLERS_FILE = resources.files("aan_core") / "controllers" / "benchmark.yaml"


def load_controllers(path=None) -> tuple[dict, tuple]:
    """A controllers file (YAML: ``controllers: {name: {law, parameters}}`` and a ``default`` list of names;
    default: :data:`CONTROLLERS_FILE`). Returns ``({name: overrides}, default)``: each controller's
    parameter changes on top of a patient's scenario, ``controller.law`` first, values checked by the
    schema. ValueError, in one line naming the file and the entry, for anything else: an unknown law, a
    parameter that is not the controller's, a value out of range."""
    where = str(path or "the shipped controllers file")
    try:
        doc = safe_yaml.load(Path(path).read_text() if path else CONTROLLERS_FILE.read_text(), where)
    except OSError as e:
        raise ValueError(f"{where}: {' '.join(str(e).split())[:300]}") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("controllers"), dict) or not doc["controllers"]:
        raise ValueError(f"{where}: expected a mapping with 'controllers: {{NAME: {{law: LAW, parameters: {{...}}}}}}'")
    out = {}
    for name, entry in doc["controllers"].items():
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: controller names are strings, got {name!r}")
        if not isinstance(entry, dict) or set(entry) - {"law", "parameters"} or "law" not in entry:
            raise ValueError(f"{where}: controller {name!r}: expected {{law: LAW, parameters: {{NAME: VALUE}}}}")
        given = entry.get("parameters", {})
        if not isinstance(given, dict):
            raise ValueError(f"{where}: controller {name!r}: parameters must be a mapping, got {str(given)[:60]!r}")
        if "controller.law" in given:
            raise ValueError(f"{where}: controller {name!r}: the law is its 'law:', not a parameter")
        out[name] = checked_controller(where, name, entry["law"], given)
    default = doc.get("default", list(out))
    if not isinstance(default, list) or not default or any(not isinstance(d, str) or d not in out for d in default):
        raise ValueError(f"{where}: 'default' must list controllers of the file by name, got {str(default)[:80]!r}")
    return out, tuple(default)


def checked_controller(where: str, name: str, law, given: dict) -> dict:
    """A controller's parameter changes ``{"controller.law": law, **given}``, each value checked by the schema
    and the whole by the scenario's checks; ValueError in one line naming ``where`` and ``name``: an unknown
    law, a parameter that is not the controller's alone or belongs to another law, a value out of range."""
    over = {"controller.law": law, **given}
    for key, value in over.items():
        spec = P.BY_NAME.get(key)
        if spec is None or spec.nodes != (P.CONTROLLER,):
            raise ValueError(f"{where}: controller {name!r}: {key!r} is not a parameter of the controller alone")
        try:
            over[key] = spec.validate(value)
        except ValueError as e:
            raise ValueError(f"{where}: controller {name!r}: {e}") from None
    own = {p.name for p in law_params()}           # every law's own parameters
    mine = {p.name for p in LAWS[over["controller.law"]].PARAMS}
    foreign = sorted(k for k in given if k in own and k not in mine)
    if foreign:
        raise ValueError(f"{where}: controller {name!r}: {', '.join(foreign)} belong(s) to another law than "
                         f"{over['controller.law']!r} (it would have no effect)")
    try:
        build(f"{where}:{name}", over)          # the scenario's checks (a PSD matrix, ranges together)
    except ScenarioError as e:
        raise ValueError(f"{where}: controller {name!r}: {e}") from None
    return over


#: the shipped controllers (name → parameter changes) and the default selection
CONTROLLERS, DEFAULT_CONTROLLERS = load_controllers()


#: metric → (label, unit): per patient and trial, from the controller's trial summary
METRICS = {
    "rms_error": ("RMS error", "rad"), "final_error": ("final error", "rad"),
    "robot_work": ("robot work", "J"), "assist_work": ("robot work beyond the lift", "J"),
    "rms_robot_torque": ("RMS robot torque", "N·m"),
    "patient_effort": ("patient effort", "N·m"), "participation": ("participation (torque)", ""),
    "work_share": ("participation (work)", ""), "sparc": ("SPARC", ""),
    "stiffness": ("mean stiffness", "N·m/rad"), "observer_error": ("observer error", "N·m"),
    "fault": ("faulted", ""),
}
TABLE = ("rms_error", "final_error", "work_share", "participation", "patient_effort", "robot_work",
         "assist_work", "rms_robot_torque", "sparc", "observer_error", "fault")
#: metric → the direction of "better" in the paired comparison (:mod:`stats`): lower errors, robot work and
#: torque (assist as needed: less assistance), observer error and faults; higher participation (both)
#: and SPARC (smoother: nearer 0); none for the patient's effort (a patient pulling against a stiff robot
#: has a high effort: it is not participation), the robot's work beyond the lift (negative where the robot
#: takes energy out of the patient's movement: less is not less assistance) and the mean stiffness (a
#: means, not an outcome)
BETTER = {"rms_error": ST.LOWER, "final_error": ST.LOWER, "robot_work": ST.LOWER, "assist_work": ST.NONE,
          "rms_robot_torque": ST.LOWER,
          "patient_effort": ST.NONE, "participation": ST.HIGHER, "work_share": ST.HIGHER, "sparc": ST.HIGHER,
          "stiffness": ST.NONE, "observer_error": ST.LOWER, "fault": ST.LOWER}
#: a study's outcomes compared paired (:data:`protocol.OUTCOMES`; the baseline and the first training trial's
#: effort come before any training and are the same under every controller; the in-training error is the
#: RMS error's row): lower errors, higher gains, a higher effort change (less slacking)
OUTCOME_BETTER = {"probe_error": ST.LOWER, "retention_error": ST.LOWER,
                  "probe_gain": ST.HIGHER, "retention_gain": ST.HIGHER, "effort_change": ST.HIGHER}
#: the metrics bounded in [0, 1] (shares): summarised by median and quartiles in the table and the figures
BOUNDED = ("work_share", "participation")


def _with_unit(label: str, unit: str) -> str:
    """``label (unit)``, or the label alone for a dimensionless quantity."""
    return label + (f" ({unit})" if unit else "")


def _label(key: str) -> str:
    """A metric's label with its unit: ``RMS error (rad)``."""
    return _with_unit(*METRICS[key])


def _value(t, key, sc=None):
    if key == "assist_work":
        # the robot's work less the lift: what gravity compensation does from the trial's start pose (the
        # task's initial pose: every trial starts from it) to its end is V(q(T)) − V(q(0)), whatever the path
        if t.robot_work is None or not sc["reset_each_trial"]:
            return math.nan
        k = link_constants(sc.robot)
        return float(t.robot_work - (potential_energy(k, *t.final_position) - potential_energy(k, *sc.initial_state[0])))
    if key == "fault":
        # a trial the controller could not keep in hand: its velocity limit latched, or a command at the
        # controller's own saturation; 1 or 0, so that a mean is the fraction of such trials
        at_limit = t.max_abs_torque >= (1 - 1e-9) * min(sc["limits.command_torque"])
        return float(bool(t.velocity_fault) or bool(at_limit))
    if key == "final_error":
        return math.hypot(*t.tracking_error)
    if key == "stiffness":
        (k11, _), (_, k22) = t.mean_stiffness
        return 0.5 * (k11 + k22)
    v = getattr(t, key)
    return math.nan if v is None else float(v)


def run_chunk(cohort: Cohort, seed: int, controller: dict, start: int, stop: int, trials: int,
              protocol: PR.Protocol | None = None, learner: str = "per_trial") -> dict:
    """Patients ``start .. stop − 1`` of ``cohort`` under ``controller`` (its parameter changes,
    :func:`load_controllers`), together on the batch engine.
    Returns ``{"start": start, "classes": [...], metric: (n, trials) array}`` (:data:`METRICS`).

    ``protocol`` (:mod:`protocol`): the study's blocks (``trials`` is then the protocol's), and
    the patient's own state per trial (:data:`protocol.PATIENT_STATE`: ``learned_effort``, ``capacity``,
    ``capped``), each (n, trials);
    ``learner``: the patients' learner (:data:`protocol.LEARNERS`). None: every trial under the controller
    (the benchmark without a protocol)."""
    return run_side_by_side(cohort, seed, {"": controller}, start, stop, trials, protocol, learner)[""]


def run_side_by_side(cohort: Cohort, seed: int, controllers: dict, start: int, stop: int, trials: int,
                     protocol: PR.Protocol | None = None, learner: str = "per_trial") -> dict:
    """:func:`run_chunk` of each of ``controllers`` (name → parameter changes) on the same patients:
    ``{name: run_chunk's result}``. In a study (a ``protocol`` or the ``per_phase`` learner) the controllers
    run side by side on one batch of plants, patients and observer (:func:`protocol.run_studies`: each
    controller's numbers are those it has alone); without, one after the other (:func:`batch.simulate_batch`).
    A law's error (:class:`laws.LawError`) names its controller (``group``: its index in ``controllers``)."""
    names = list(controllers)
    classes = [cohort.draw(seed, i)[0] for i in range(start, stop)]
    out = {}
    if protocol is None and learner == "per_trial":
        for g, name in enumerate(names):
            scs = [cohort.patient(seed, i, dict(controllers[name], trials=trials))[1] for i in range(start, stop)]
            try:
                results = simulate_batch(scs, observer=True)
            except LawError as e:
                raise LawError(e.args[0], e.run, group=g) from None
            out[name] = {"start": start, "classes": classes} | _metrics(scs, [r.trials for r in results])
        return out
    protocol = protocol or PR.training_only(trials)
    # the unassisted trials run the controllers' task (their settings outside the controller): controllers
    # whose tasks differ run apart, each set with its own unassisted runs
    tasks = {}
    for g, name in enumerate(names):
        task = {k: v for k, v in controllers[name].items() if set(P.BY_NAME[k].nodes) != {P.CONTROLLER}}
        tasks.setdefault(json.dumps(task, sort_keys=True, default=str), (task, []))[1].append(g)
    n = protocol.trials
    for task, members in tasks.values():
        groups = [[cohort.patient(seed, i, dict(controllers[names[g]], trials=n))[1] for i in range(start, stop)]
                  for g in members]
        free = [cohort.patient(seed, i, task | dict(PR.UNASSISTED, trials=n))[1] for i in range(start, stop)]
        try:
            studies = PR.run_studies(groups, free, protocol, learner, [names[g] for g in members])
        except LawError as e:
            raise LawError(e.args[0], e.run, group=None if e.group is None else members[e.group]) from None
        for g, scs, (study, own) in zip(members, groups, studies):
            out[names[g]] = {"start": start, "classes": classes} | own | _metrics(scs, study)
    return {name: out[name] for name in names}


def _metrics(scs, trials) -> dict:
    """``{metric: (n, trials) array}`` (:data:`METRICS`) of each patient's trials."""
    return {key: np.array([[_value(t, key, sc) for t in row] for sc, row in zip(scs, trials)]) for key in METRICS}


def controller_groups(names: list, tasks: int, workers: int) -> list[list]:
    """``names`` (the controllers) in groups run side by side (:func:`run_side_by_side`): as few groups as
    leave each of ``workers`` a task, when ``tasks`` (seeds × patient chunks) alone do not; sizes within one."""
    k = min(len(names), max(1, -(-workers // max(tasks, 1))))
    q, r = divmod(len(names), k)
    edges = np.cumsum([0] + [q + 1] * r + [q] * (k - r))
    return [names[a:b] for a, b in zip(edges, edges[1:])]


def chunks(patients: int, size: int) -> list[tuple[int, int]]:
    return [(a, min(a + size, patients)) for a in range(0, patients, size)]


class Progress:
    """One line on stderr, rewritten: tasks and patient runs done, elapsed and estimated time left."""

    def __init__(self, tasks: int, runs: int, stream=sys.stderr):
        self.tasks, self.runs, self.stream = tasks, runs, stream
        self.done_tasks = self.done_runs = 0
        self.t0 = time.perf_counter()

    def step(self, runs: int):
        self.done_tasks += 1
        self.done_runs += runs
        if self.stream is None:
            return
        el = time.perf_counter() - self.t0
        frac = self.done_runs / self.runs
        left = el * (1 - frac) / frac if frac else math.nan
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        end = "\n" if self.done_tasks == self.tasks else ""
        print(f"\rbenchmark [{bar}] {self.done_runs}/{self.runs} patient runs, {el:.0f} s, ~{left:.0f} s left  ",
              end=end, file=self.stream, flush=True)


def local_cluster(workers: int | None = None):
    """A Dask LocalCluster of ``workers`` processes (default: the machine's cores), one thread each (the
    batch engine is single-threaded numpy), its dashboard on any free port, its logs quiet."""
    from dask.distributed import LocalCluster
    return LocalCluster(n_workers=workers or os.cpu_count() or 1, threads_per_worker=1, processes=True,
                        dashboard_address=":0", silence_logs=40)


def run(cohort: Cohort, controllers: dict, patients: int, trials: int, seed=0, chunk: int = 250,
        scheduler: str = "none", workers: int | None = None, stream=sys.stderr,
        protocol: PR.Protocol | None = None, learner: str = "per_trial") -> dict:
    """Run the benchmark of ``controllers`` (name → parameter changes, :func:`load_controllers`); returns
    ``{controller: {metric: (patients, trials) array}, "classes": [...], "seeds": [...]}`` (with a
    ``protocol`` or the ``per_phase`` learner also the patient's state, :data:`protocol.PATIENT_STATE`,
    :func:`run_chunk`).

    ``seed``: the cohort's seed, or a sequence of seeds: each draws ``patients`` patients, and the result is
    their concatenation in the seeds' order (``(len(seeds) * patients, trials)`` arrays; ``seeds``: each
    row's seed, ``classes`` its class), row ``k`` the same patient under every controller.
    ``scheduler``: ``none`` (this process), ``local`` (a Dask LocalCluster of ``workers`` processes,
    one thread each; default: the machine's cores) or a Dask scheduler's address.
    """
    seeds = [int(seed)] if np.ndim(seed) == 0 else [int(s) for s in seed]
    parts = chunks(patients, chunk)
    names = list(controllers)

    def tasks(workers: int) -> list:
        """(seed, controllers side by side, start, stop): every worker a task where there are enough; without
        a study a controller each (its runs are a batch of their own: grouping would only balance worse)."""
        study = protocol is not None or learner != "per_trial"
        groups = controller_groups(names, len(seeds) * len(parts), workers) if study else [[n] for n in names]
        return [(s, tuple(grp), a, b) for s in seeds for grp in groups for a, b in parts]

    def named(s, grp, a, b, e: LawError) -> LawError:
        """A law's broken contract said in the benchmark's terms: the controller and the cohort's patient
        (a chunk's run ``e.run`` is patient ``a + e.run``); its trial counts the controller's own trials
        (in a study, those of its training blocks)."""
        c = grp[e.group] if e.group is not None else ", ".join(grp)
        who = f"patient {a + e.run}" if e.run is not None else f"patients {a}-{b - 1}"
        seed_ = f" of seed {s}" if len(seeds) > 1 else ""
        return LawError(f"controller {c}, {who}{seed_}: {e}", None if e.run is None else a + e.run)

    def progress(n_tasks: int) -> Progress:
        return Progress(n_tasks, len(seeds) * patients * len(controllers), stream)
    got = {}
    if scheduler == "none":
        todo = tasks(1)
        prog = progress(len(todo))
        for s, grp, a, b in todo:
            try:
                res = run_side_by_side(cohort, s, {c: controllers[c] for c in grp}, a, b, trials, protocol, learner)
            except LawError as e:
                raise named(s, grp, a, b, e) from None
            got.update({(s, c, a): res[c] for c in grp})
            prog.step((b - a) * len(grp))
    else:
        _run_dask(cohort, controllers, tasks, trials, protocol, learner, scheduler, workers, got, progress, named)
    # a patient's class comes from (seed, index) alone: the same under every controller
    first = names[0]
    out = {"classes": [x for s in seeds for a, _ in parts for x in got[(s, first, a)]["classes"]],
           "seeds": [s for s in seeds for _ in range(patients)]}
    for c in controllers:
        keys = list(METRICS) + [k for k in PR.PATIENT_STATE if k in got[(seeds[0], c, 0)]]
        out[c] = {k: np.concatenate([got[(s, c, a)][k] for s in seeds for a, _ in parts]) for k in keys}
    return out


def _run_dask(cohort, controllers, tasks, trials, protocol, learner, scheduler, workers, got, progress, named):
    """:func:`run`'s ``tasks(workers)`` ((seed, controllers, start, stop)) on Dask: each controller's result
    into ``got[(seed, controller, start)]``, a ``progress`` stepped, a law's error ``named``."""
    from dask.distributed import Client, as_completed
    cluster = local_cluster(workers) if scheduler == "local" else None
    try:
        with Client(cluster if cluster is not None else scheduler, timeout="10s") as client:
            if cluster is None:
                # equal to the bit needs the same libraries everywhere: a mismatch is refused, named
                try:
                    client.get_versions(check=True)
                except ValueError as e:
                    raise ValueError("the Dask cluster's libraries differ from this process's: "
                                     + " ".join(str(e).split())[:400]) from None
            todo = tasks(sum(w.get("nthreads", 1) for w in client.scheduler_info()["workers"].values()) or 1)
            prog = progress(len(todo))
            futures = {client.submit(run_side_by_side, cohort, s, {c: controllers[c] for c in grp}, a, b, trials,
                                     protocol, learner, pure=False): (s, grp, a, b)
                       for s, grp, a, b in todo}
            for fut in as_completed(futures):
                s, grp, a, b = futures[fut]
                try:
                    res = fut.result()
                except LawError as e:
                    raise named(s, grp, a, b, e) from None
                got.update({(s, c, a): res[c] for c in grp})
                prog.step((b - a) * len(grp))
    finally:
        if cluster is not None:
            cluster.close()


# -- sweeps: a controller's main gain over values -------------------------------------------------

#: law → its main gain, the parameter ``--sweep NAME=V1,...`` sets (``--sweep NAME:PARAM=...`` names
#: another): the stiffness K of the fixed law (a value v is K = v I), the learning gain g_R of the
#: error-based law, g of the leaky-error law, the allowable error r* of the minimal law (its stiffness
#: follows from it), the forgetting factor γ of the paper's laws
MAIN_GAIN = {"fixed": "fixed.stiffness", "error_based": "error_based.gain", "leaky_error": "leaky_error.gain",
             "minimal": "minimal.motion_reference", "proposed": "controller.gamma",
             "compensated": "controller.gamma"}


def parse_sweep(text: str) -> tuple[str, str | None, list[float]]:
    """``NAME=V1,V2,...`` or ``NAME:PARAM=V1,...`` → ``(NAME, PARAM or None, [V1, ...])``; ValueError in one
    line for anything else (no ``=``, a value that is not a number, a value twice)."""
    head, eq, tail = text.partition("=")
    name, _, param = head.partition(":")
    try:
        values = [float(v) for v in tail.split(",")]
    except ValueError:
        values = []
    if not eq or not name.strip() or not values or not all(map(math.isfinite, values)):
        raise ValueError(f"--sweep {text!r}: expected CONTROLLER=V1,V2,... or CONTROLLER:PARAMETER=V1,V2,... "
                         f"(numbers)")
    if len(set(values)) != len(values):
        raise ValueError(f"--sweep {text!r}: a value is given twice")
    return name.strip(), param.strip() or None, values


def sweep_variants(known: dict, selected: dict, sweeps: list[str]) -> tuple[dict, list[dict]]:
    """The controllers to run: ``selected`` (name → parameter changes) with each swept controller (``sweeps``,
    :func:`parse_sweep`; a controller of ``known``, selected or not) replaced, in its place or at the end, by
    one variant per value, named ``NAME@VALUE``, its parameter (default :data:`MAIN_GAIN` of its law) set to
    the value (a 2×2 matrix parameter to VALUE·I). Returns ``(controllers, records)``, a record per sweep:
    ``{"controller", "parameter", "values", "variants"}``. ValueError in one line: an unknown controller, a
    controller swept twice, a parameter not the controller's, a value out of range."""
    out, records, swept = {}, [], {}
    for text in sweeps:
        name, param, values = parse_sweep(text)
        if name not in known:
            raise ValueError(f"--sweep {text!r}: unknown controller {name!r}; known: {', '.join(known)}")
        if name in swept:
            raise ValueError(f"--sweep: controller {name!r} is swept twice")
        base = dict(known[name])
        law = base["controller.law"]
        param = param or MAIN_GAIN.get(law)
        if param is None:
            raise ValueError(f"--sweep {text!r}: law {law!r} has no main gain: name one, {name}:PARAMETER=...")
        variants = dict(variant(name, base, param, v) for v in values)
        swept[name] = variants
        records.append({"controller": name, "parameter": param, "values": values, "variants": list(variants)})
    for name, over in selected.items():
        out |= swept.pop(name) if name in swept else {name: over}
    for variants in swept.values():
        out |= variants
    return out, records


def variant(name: str, base: dict, param: str, v: float) -> tuple[str, dict]:
    """Controller ``name`` (its parameter changes ``base``, with ``controller.law``) at ``param`` = ``v`` (a
    2×2 matrix parameter: ``v I``): ``("NAME@v", its checked parameter changes)``."""
    spec = P.BY_NAME.get(param)
    value = (v, 0.0, 0.0, v) if spec is not None and getattr(spec, "length", None) == 4 else v
    given = {k: x for k, x in base.items() if k != "controller.law"} | {param: value}
    return f"{name}@{v:g}", checked_controller("--sweep", f"{name}@{v:g}", base["controller.law"], given)


def _calibration(res: dict) -> tuple[list, np.ndarray]:
    """The seeds of ``res`` in order, and the calibration cohort's rows: the first seed's patients, or every
    patient with one seed (:func:`match_error`, :func:`tune_to_error`)."""
    seeds = np.asarray(res["seeds"])
    order = sorted(set(seeds.tolist()))
    return order, (seeds == order[0] if len(order) > 1 else np.ones(len(seeds), dtype=bool))


def _training_error(m: dict, protocol, rows=slice(None)) -> float:
    """The mean over the patients ``rows`` of each one's mean in-training RMS error (rad), of one
    controller's per-trial arrays ``m`` (:func:`patient_values`)."""
    return float(np.nanmean(patient_values(m, protocol)["rms_error"][rows]))


#: the tuning's steps on the calibration cohort (:func:`tune_to_error`), and how near the target it stops
TUNE_STEPS, TUNE_TOLERANCE = 5, 0.002


def tune_to_error(res: dict, records: list[dict], target: float, run_variant, protocol=None,
                  steps: int = TUNE_STEPS, tolerance: float = TUNE_TOLERANCE) -> list[dict]:
    """Each swept controller (``records``) tuned on the calibration cohort (the first seed's patients, or all
    with one seed, as :func:`match_error`) to the mean in-training RMS error ``target`` (rad): from the pair
    of adjacent swept values whose errors bracket it, regula falsi (Illinois) on the main gain, each step a
    run of the calibration patients, until the error is within ``tolerance`` × ``target`` or ``steps`` runs;
    the value rounded to 4 significant digits (it names the variant). ``run_variant(record, value,
    calibration_only)`` runs one value and returns ``(name, {metric: (P, trials)})``, of the calibration
    patients or of every seed's. The tuned variant is added to ``res`` and its record (its ``values``,
    ``variants``). Returns per record ``{"controller", "value", "variant", "calibration_error", "steps",
    "bracketed"}``; ``bracketed`` False: the target is outside the sweep's errors, nothing is run."""
    _, calib = _calibration(res)
    err = lambda m, rows=slice(None): _training_error(m, protocol, rows)               # noqa: E731
    out = []
    for r in records:
        pairs = sorted((v, err(res[c], calib)) for v, c in zip(r["values"], r["variants"]))
        bracket = next(((a, b) for a, b in zip(pairs, pairs[1:]) if (a[1] - target) * (b[1] - target) <= 0), None)
        if bracket is None:
            out.append({"controller": r["controller"], "value": None, "variant": None, "calibration_error": None,
                        "steps": 0, "bracketed": False})
            continue
        (va, fa), (vb, fb) = ((v, e - target) for v, e in bracket)
        best = min(bracket, key=lambda p: abs(p[1] - target))             # (value, error)
        side, n, tried = 0, 0, {}
        while n < steps and abs(best[1] - target) > tolerance * target and fa != fb:
            v = float(f"{vb - fb * (vb - va) / (fb - fa):.4g}")
            if not min(va, vb) < v < max(va, vb):                 # the rounding left the bracket: done
                break
            tried[v] = run_variant(r, v, True)
            e = err(tried[v][1])
            n += 1
            best = min(best, (v, e), key=lambda p: abs(p[1] - target))
            f = e - target
            if f * fb > 0:                                      # v on b's side: b moves, a stays
                vb, fb = v, f
                fa = fa / 2 if side == -1 else fa              # Illinois: a stays twice, its error halved
                side = -1
            else:
                va, fa = v, f
                fb = fb / 2 if side == 1 else fb
                side = 1
        v = best[0]
        name = r["variants"][r["values"].index(v)] if v in r["values"] else None
        if name is None:                                        # a new value: every seed's patients
            one_seed = bool(calib.all())                        # its calibration run was every patient
            name, rows = tried[v] if one_seed else run_variant(r, v, False)
            res[name] = rows
            at = int(np.searchsorted(r["values"], v)) if r["values"] == sorted(r["values"]) else len(r["values"])
            r["values"].insert(at, v)                           # in the sweep's order, for the front
            r["variants"].insert(at, name)
        out.append({"controller": r["controller"], "value": v, "variant": name,
                    "calibration_error": best[1], "steps": n, "bracketed": True})
    return out


# -- summaries -----------------------------------------------------------------------------------

def _ms(x):
    """Mean, sd (ddof 1), median and quartiles (:func:`stats.quartiles`) of the finite values of ``x``; None
    when none is finite."""
    x = ST.finite(x)
    if not x.size:
        return None
    return {"mean": float(np.mean(x)), "sd": float(np.std(x, ddof=1)) if x.size > 1 else 0.0} | ST.quartiles(x)


def patient_values(m: dict, protocol: PR.Protocol | None = None) -> dict:
    """One controller's per-patient values ``{key: (P,)}`` from its per-trial arrays ``m`` (:func:`run`):
    each metric's mean over the trials (with a ``protocol``, over its training trials; NaN where no trial
    is finite), and with a protocol each of :data:`OUTCOME_BETTER` (:func:`protocol.outcomes`)."""
    rows = slice(None) if protocol is None else protocol.mask("training")
    with np.errstate(all="ignore"):
        out = {k: np.nanmean(v[:, rows], axis=1) if np.isfinite(v[:, rows]).any()
               else np.full(len(v), np.nan) for k, v in m.items()}
    if protocol is not None:
        oc = PR.outcomes(m["rms_error"], m, protocol)
        out |= {k: oc[k] for k in OUTCOME_BETTER}
    return out


def summarise(res: dict, controllers: dict, protocol: PR.Protocol | None = None) -> dict:
    """Per controller: per metric the mean ± sd over patients of each patient's mean over the trials
    (``table``; with a ``protocol``, over its training trials), the same per class (``classes``), and per
    trial over patients (``per_trial``). With a ``protocol`` also ``outcomes`` (:func:`protocol.outcomes`,
    mean ± sd over patients) and ``blocks``: per block the mean ± sd over patients of each patient's mean
    over the block's trials of :data:`BLOCK_METRICS`."""
    classes = np.array(res["classes"])
    out = {}
    for c in controllers:
        m = res[c]
        per_patient = patient_values(m, protocol)
        out[c] = {
            "overrides": {k: list(v) if isinstance(v, tuple) else v for k, v in controllers[c].items()},
            "table": {k: _ms(per_patient[k]) for k in METRICS},
            "classes": {str(cl): {k: _ms(per_patient[k][classes == cl]) for k in METRICS}
                        for cl in sorted(set(classes))},
            "per_trial": {k: [_ms(m[k][:, i]) for i in range(m[k].shape[1])] for k in m},
        }
        if protocol is not None:
            oc = PR.outcomes(m["rms_error"], m, protocol)
            out[c]["outcomes"] = {k: _ms(v) for k, v in oc.items()}
            out[c]["outcome_classes"] = {str(cl): {k: _ms(v[classes == cl]) for k, v in oc.items()}
                                         for cl in sorted(set(classes))}
            which = np.array(protocol.trial_blocks())
            with np.errstate(all="ignore"):
                out[c]["blocks"] = {b.name: {k: _ms(np.nanmean(m[k][:, which == kb], axis=1)) for k in BLOCK_METRICS}
                                    for kb, b in enumerate(protocol.blocks)}
    return out


#: what the per-block summary gives (``summarise``'s ``blocks``)
BLOCK_METRICS = ("rms_error", "learned_effort", "work_share", "patient_effort", "capacity", "capped")
#: the learning outcome's ranking against in-training error (``rankings``)
RANKED = ("training_error", "probe_error", "retention_error")


def rankings(summary: dict) -> dict | None:
    """The controllers from the lowest to the highest mean of each of :data:`RANKED` (a study's outcomes;
    None without them), and ``differs``: whether the probe or the retention error ranks them otherwise
    than the in-training error."""
    if not all("outcomes" in s for s in summary.values()):
        return None
    mean = lambda c, k: math.nan if summary[c]["outcomes"][k] is None else summary[c]["outcomes"][k]["mean"]
    out = {k: PR.ranking({c: mean(c, k) for c in summary}) for k in RANKED}
    have = [k for k in RANKED[1:] if all(math.isfinite(mean(c, k)) for c in summary)]
    out["differs"] = {k: out[k] != out["training_error"] for k in have}
    return out


def ranking_lines(rank: dict) -> list[str]:
    """The rankings (:func:`rankings`) in words."""
    lines = [f"ranked by {PR.OUTCOMES[k][0]} (lowest first): {' < '.join(rank[k])}" for k in RANKED
             if k == "training_error" or k in rank["differs"]]
    for k, d in rank["differs"].items():
        lines.append(f"{PR.OUTCOMES[k][0]} ranks the controllers "
                     f"{'differently from in-training error' if d else 'as in-training error does'}")
    return lines


def _cell(ms, digits=3, key=None):
    """``mean ± sd``; for a metric of :data:`BOUNDED` ``median [q1, q3]``."""
    if ms is None:
        return "-"
    if key in BOUNDED:
        return f"{ms['median']:.{digits}f} [{ms['q1']:.{digits}f}, {ms['q3']:.{digits}f}]"
    return f"{ms['mean']:.{digits}f} ± {ms['sd']:.{digits}f}"


def table(summary: dict, class_names) -> str:
    """The controller × metric table (mean ± sd over patients; the metrics of :data:`BOUNDED`: median
    [q1, q3]), then a block per class; with a study's
    outcomes (``summarise`` with a protocol) the outcomes, the blocks and the rankings after them."""
    lines = []
    head = ["controller"] + [_label(k) for k in TABLE]
    rows = [[c] + [_cell(s["table"][k], key=k) for k in TABLE] for c, s in summary.items()]
    lines += _grid(head, rows)
    for cl in class_names:
        lines += ["", f"class {cl}:"]
        rows = [[c] + [_cell(s["classes"].get(cl, {}).get(k), key=k) for k in TABLE] for c, s in summary.items()]
        lines += _grid(head, rows)
    rank = rankings(summary)
    if rank is None:
        return "\n".join(lines)
    lines += ["", "outcomes (mean ± sd over patients; errors are each patient's mean RMS error over the "
                  "condition's trials; effort: the learned feed-forward the trial starts with):"]
    head = ["controller"] + [_with_unit(*PR.OUTCOMES[k]) for k in PR.OUTCOMES]
    lines += _grid(head, [[c] + [_cell(s["outcomes"][k]) for k in PR.OUTCOMES] for c, s in summary.items()])
    names = list(next(iter(summary.values()))["blocks"])
    for k in BLOCK_METRICS:
        how = "median [q1, q3]" if k in BOUNDED else "mean ± sd"
        lines += ["", f"per block: {_block_label(k)} ({how} over patients of each patient's block mean):"]
        lines += _grid(["controller"] + names, [[c] + [_cell(s["blocks"][b][k], key=k) for b in names]
                                                for c, s in summary.items()])
    lines += [""] + ranking_lines(rank)
    return "\n".join(lines)


# -- the paired comparison against a reference --------------------------------------------------

def default_reference(controllers: dict, known: dict | None = None) -> str:
    """``fixed`` where it is among ``controllers`` (name → parameter changes); else, ``fixed`` of ``known``
    swept, its variant that runs ``known["fixed"]``'s own parameters (``fixed@50`` of the shipped file), if
    one does; else the first controller."""
    if "fixed" in controllers:
        return "fixed"
    same = [c for c, over in controllers.items() if known and c.startswith("fixed@") and over == known.get("fixed")]
    return same[0] if same else next(iter(controllers))


def _groups(classes) -> dict:
    """``{"all": (P,) True, class: (P,) mask}`` over the patients' ``classes``, classes sorted."""
    classes = np.asarray(classes)
    return {"all": np.ones(len(classes), dtype=bool)} | {str(c): classes == c for c in sorted(set(classes.tolist()))}


def paired_comparison(res: dict, controllers, reference: str, seed: int, protocol: PR.Protocol | None = None,
                      resamples: int = 9999, confidence: float = 0.95, rows=None) -> dict:
    """Every controller of ``controllers`` (names of ``res``, :func:`run`) against ``reference``, paired by
    patient (row k of ``res`` is one patient, of one cohort seed, under every controller): per group
    (``all`` and each class) and key (:data:`BETTER`, with a ``protocol`` also :data:`OUTCOME_BETTER`) the
    difference of the per-patient values (:func:`patient_values`; controller − reference, the metric's
    unit) by :func:`stats.paired`, each bootstrap's generator from ``seed`` (:func:`stats.cell_rng`).

    ``rows``: the patients compared ((P,) bool or indices; default every row: with several seeds, the pool).
    Returns ``{"reference", "pooled", "seeds", "groups": {group: n}, "directions": {key: words},
    "comparisons": {controller: {group: {key: paired}}}}``, ``pooled`` true when the rows span several seeds,
    and with several seeds ``per_seed``: ``{seed: comparisons}`` over each seed's rows alone."""
    keep = np.arange(len(res["classes"])) if rows is None else np.arange(len(res["classes"]))[rows]
    seeds_of = np.asarray(res.get("seeds", [seed] * len(res["classes"])))[keep]
    directions = {k: BETTER[k] for k in TABLE + ("stiffness",)} | (OUTCOME_BETTER if protocol is not None else {})
    values = {c: {k: v[keep] for k, v in patient_values(res[c], protocol).items()} for c in controllers}
    groups = _groups(np.asarray(res["classes"])[keep])
    seeds = sorted(set(seeds_of.tolist()))
    out = {"reference": reference, "pooled": len(seeds) > 1, "seeds": seeds, "confidence": confidence,
           "resamples": resamples, "statistic": "median of the paired difference (controller - reference)",
           "groups": {g: int(m.sum()) for g, m in groups.items()},
           "directions": {k: ST.DIRECTION_WORDS[d] for k, d in directions.items()},
           "comparisons": ST.compare(values, reference, groups, directions, seed, confidence, resamples)}
    if len(seeds) > 1:
        out["per_seed"] = {}
        for s_ in seeds:
            mine = seeds_of == s_
            out["per_seed"][str(s_)] = ST.compare({c: {k: v[mine] for k, v in values[c].items()} for c in values},
                                                  reference, {"all": np.ones(int(mine.sum()), dtype=bool)},
                                                  directions, s_, confidence, resamples)
    return out


def front(summary: dict, records: list[dict]) -> dict:
    """The participation-versus-error front: per controller (a swept one: its variants in the sweep's
    order; any other: its one point) the points ``{"variant", "value", "training_error", "work_share",
    "participation"}``: the sweep's value (None: not swept), the mean over patients of each patient's mean
    in-training RMS error (rad) and mean work share and torque participation (shares in [0, 1])."""
    mean = lambda c, k: None if summary[c]["table"][k] is None else summary[c]["table"][k]["mean"]
    point = lambda c, v: {"variant": c, "value": v, "training_error": mean(c, "rms_error"),
                          "work_share": mean(c, "work_share"), "participation": mean(c, "participation")}
    out, seen = {}, set()
    for r in records:
        out[r["controller"]] = [point(c, v) for c, v in zip(r["variants"], r["values"])]
        seen |= set(r["variants"])
    for c in summary:
        if c not in seen:
            out[c] = [point(c, None)]
    return out


def match_error(res: dict, records: list[dict], names, reference: str, target: float, seed: int,
                protocol: PR.Protocol | None = None, resamples: int = 9999) -> dict:
    """The comparison at matched performance: per swept controller (``records``, :func:`sweep_variants`) the
    variant whose mean in-training RMS error is nearest ``target`` (rad), chosen on a calibration cohort, the
    first seed's patients when ``res`` holds several seeds (the comparison then on the others), else on the
    compared patients themselves (``in_sample``); the other controllers of ``names`` as they are; the
    reference, if swept, its chosen variant. Returns ``{"target", "calibration_seeds",
    "comparison_seeds", "in_sample", "chosen": {controller: {"variant", "value", "calibration_error",
    "comparison_error"}}, "paired"}`` (:func:`paired_comparison` of the chosen on the comparison's patients)."""
    order, calib = _calibration(res)
    rows = ~calib if len(order) > 1 else calib
    err = lambda c, m: _training_error(res[c], protocol, m)                            # noqa: E731
    chosen, swapped = {}, {}
    for r in records:
        errors = [err(c, calib) for c in r["variants"]]
        k = int(np.nanargmin([abs(e - target) for e in errors]))
        c = r["variants"][k]
        chosen[r["controller"]] = {"variant": c, "value": r["values"][k], "calibration_error": errors[k],
                                   "comparison_error": err(c, rows)}
        swapped |= {v: c for v in r["variants"]}
    matched = list(dict.fromkeys(swapped.get(c, c) for c in names))
    ref = swapped.get(reference, reference)
    return {"target": target, "calibration_seeds": order[:1], "comparison_seeds": order[1:] or order,
            "in_sample": len(order) == 1, "chosen": chosen, "controllers": matched, "reference": ref,
            "paired": (paired_comparison(res, matched, ref, seed, protocol, resamples, rows=rows)
                       if len(matched) > 1 else None)}


def front_lines(fr: dict, matched: dict | None = None) -> list[str]:
    """The front (:func:`front`) as a table, a row per point; with ``matched`` (:func:`match_error`) the
    variants chosen at the target error."""
    lines = ["", "the participation-versus-error front (mean over patients of each patient's mean; "
                 "work share and participation in [0, 1]):"]
    rows = [[c, p["variant"], "-" if p["value"] is None else f"{p['value']:g}"]
            + [_num(p[k]) for k in ("training_error", "work_share", "participation")]
            for c, pts in fr.items() for p in pts]
    lines += _grid(["controller", "variant", "value", "in-training RMS error (rad)", "work share",
                    "participation (torque)"], rows)
    if matched is not None:
        how = ("in-sample: chosen on the compared patients (one seed; --seeds 2 or more calibrates on the first)"
               if matched["in_sample"] else f"chosen on seed {matched['calibration_seeds'][0]}, compared on "
               f"seed(s) {', '.join(map(str, matched['comparison_seeds']))}")
        lines += ["", f"matched in-training error {matched['target']:g} rad ({how}):"]
        rows = [[c, m["variant"], f"{m['value']:g}", _num(m["calibration_error"]), _num(m["comparison_error"])]
                for c, m in matched["chosen"].items()]
        lines += _grid(["controller", "chosen", "value", "calibration error (rad)", "compared error (rad)"], rows)
        for t in matched.get("tuned") or ():
            lines.append(f"{t['controller']}: tuned on the calibration patients in {t['steps']} run(s) to "
                         f"{t['value']:g} ({_num(t['calibration_error'])} rad)" if t["bracketed"] else
                         f"{t['controller']}: not tuned: {matched['target']:g} rad is outside the errors of its "
                         f"swept values, so it is compared at its nearest")
        lines += (paired_lines(matched["paired"]) if matched["paired"] is not None
                  else ["(one controller at the matched error: nothing to compare it with)"])
    return lines


def _num(x, digits=3) -> str:
    return "-" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


#: fewer patients in a group than this: the table says its bootstrap interval is not to be trusted
FEW = 10


def _label_any(key: str) -> str:
    """A metric's label (:data:`METRICS`) or an outcome's (:data:`protocol.OUTCOMES`), with its unit."""
    if key in METRICS:
        return _label(key)
    return _with_unit(*PR.OUTCOMES[key])


def _pcell(p, digits=3, short=False) -> str:
    """One paired comparison in a cell: ``median Δ [CI] dz d_z, k/n better, q Q`` (``short``: the median
    and CI); ``q``: the table's Benjamini-Hochberg adjusted p (:func:`stats.adjust`)."""
    if p is None:
        return "-"
    f = lambda x: "-" if x is None or not math.isfinite(x) else f"{x:+.{digits}f}"
    dz = "-" if p["d_z"] is None else f"{p['d_z']:+.2f}"
    ci = "[-]" if not math.isfinite(p["ci_low"]) else f"[{f(p['ci_low'])}, {f(p['ci_high'])}]"
    text = f"{f(p['median'])} {ci}" + ("" if short else f" dz {dz}")
    if p["better"] is not None and not short:
        text += f", {round(p['better'] * p['n'])}/{p['n']} better"
    if p.get("q") is not None and not short:
        text += ", q<0.001" if p["q"] < 0.001 else f", q {p['q']:.3f}"
    return text


def _tests(comparisons: dict) -> int:
    """How many cells of a comparison table its q is adjusted over (:func:`stats.adjust`)."""
    return sum(c is not None and c.get("q") is not None
               for by_group in comparisons.values() for by_key in by_group.values() for c in by_key.values())


def paired_lines(pc: dict) -> list[str]:
    """The paired comparison (:func:`paired_comparison`) as a table per controller: a row per key (its
    direction of "better"), a column per group; with several seeds, the median Δ of the main keys per seed."""
    groups = list(pc["groups"])
    seeds = pc["seeds"]
    where = (f"pooled over seeds {', '.join(map(str, seeds))} (each seed's patients drawn anew)" if pc["pooled"]
             else f"seed {seeds[0]}")
    lines = ["", f"paired against {pc['reference']} (the same patients under both; {where}): the median over "
             f"patients of controller - reference [bootstrap {pc['confidence']:.0%} CI of that median, "
             f"{pc['resamples']} resamples], dz = mean/sd of the differences, the patients where the "
             f"controller is better, and q: the Wilcoxon signed-rank p adjusted for the table's "
             f"{_tests(pc['comparisons'])} claims, its metrics with a better direction (Benjamini-Hochberg; "
             f"q < 0.05 holds the false discovery rate at 5 %):"]
    if min(pc["groups"].values()) < FEW:
        lines.append(f"(a group of fewer than {FEW} patients: its interval is a bootstrap of too few to be trusted)")
    head = ["metric: better"] + [f"{g} (n {n})" for g, n in pc["groups"].items()]
    for c, by_group in pc["comparisons"].items():
        lines += ["", f"{c} - {pc['reference']}:"]
        rows = [[f"{_label_any(k)}: {pc['directions'][k].split(' is')[0]}"] + [_pcell(by_group[g][k]) for g in groups]
                for k in pc["directions"]]
        lines += _grid(head, rows)
    if "per_seed" in pc:
        keys = [k for k in ("rms_error", "work_share") if k in pc["directions"]]
        lines += ["", f"per seed (all its patients): the median of controller - {pc['reference']} [its CI]:"]
        head = ["controller", "metric"] + [f"seed {s}" for s in seeds]
        rows = [[c, _label_any(k)] + [_pcell(pc["per_seed"][str(s)][c]["all"][k], short=True) for s in seeds]
                for c in pc["comparisons"] for k in keys]
        lines += _grid(head, rows)
    return lines


def _block_label(key: str) -> str:
    return _with_unit(*PR.PATIENT_STATE[key]) if key in PR.PATIENT_STATE else _label(key)


def _grid(head, rows):
    w = [max(len(str(r[i])) for r in [head] + rows) for i in range(len(head))]
    fmt = lambda r: "  ".join(str(x).ljust(w[i]) for i, x in enumerate(r))
    return [fmt(head), "  ".join("-" * x for x in w)] + [fmt(r) for r in rows]


def plot(res: dict, summary: dict, controllers, out_dir: str, rec: dict | None = None,
         fr: dict | None = None, protocol: PR.Protocol | None = None) -> list[str]:
    """Figures: learning curves per controller (mean ± sd; the metrics of :data:`BOUNDED` median and
    quartiles), box plots per class, participation against error, with a front ``fr`` (:func:`front`)
    ``front.png``, with the patient's own state per trial (a study, ``protocol``) ``patient_state.png``
    (:func:`plot_patient_state`); each stamped with the reproducibility record ``rec`` (:func:`record`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    d = Path(out_dir)
    d.mkdir(parents=True, exist_ok=True)
    paths = []
    fig, axes = plt.subplots(2, 2, figsize=(10, 7), constrained_layout=True)
    for ax in axes.flat:
        ax.set_prop_cycle(color=_colors(len(controllers)))
    for ax, key in zip(axes.flat, ("rms_error", "work_share", "patient_effort", "stiffness")):
        for c in controllers:
            rows = summary[c]["per_trial"][key]
            x = np.arange(1, len(rows) + 1)
            mean, low, high = _curve(rows, key in BOUNDED)
            ax.plot(x, mean, marker="o", ms=3, label=c)
            ax.fill_between(x, low, high, alpha=0.15)
        how = "median, quartiles" if key in BOUNDED else "mean ± sd"
        ax.set(xlabel="trial", ylabel=_label(key), title=f"{METRICS[key][0]} ({how})")
        ax.grid(alpha=0.3)
    axes.flat[0].legend(fontsize=8)
    paths.append(str(d / "learning_curves.png"))
    _save(fig, paths[-1], rec)
    plt.close(fig)
    classes = np.array(res["classes"])
    names = sorted(set(classes))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    for ax, key in zip(axes, ("rms_error", "work_share")):
        data, pos, ticks = [], [], []
        for g, cl in enumerate(names):
            for k, c in enumerate(controllers):
                v = np.nanmean(res[c][key][classes == cl], axis=1)
                data.append(v[np.isfinite(v)])
                pos.append(g * (len(controllers) + 1) + k)
            ticks.append(g * (len(controllers) + 1) + (len(controllers) - 1) / 2)
        bp = ax.boxplot(data, positions=pos, widths=0.7, patch_artist=True, showfliers=False)
        colors = _colors(len(controllers))
        for i, box in enumerate(bp["boxes"]):
            box.set_facecolor(colors[i % len(controllers)])
        ax.set_xticks(ticks, names)
        ax.set(ylabel=_label(key), title=f"{METRICS[key][0]} per class (patient means)")
        ax.grid(alpha=0.3, axis="y")
    axes[0].legend([bp["boxes"][k] for k in range(len(controllers))], list(controllers), fontsize=8)
    paths.append(str(d / "classes.png"))
    _save(fig, paths[-1], rec)
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(6, 5), constrained_layout=True)
    ax.set_prop_cycle(color=_colors(len(controllers)))
    for c in controllers:
        ax.scatter(np.nanmean(res[c]["rms_error"], axis=1), np.nanmean(res[c]["work_share"], axis=1), s=6,
                   alpha=0.5, label=c)
    ax.set(xlabel="RMS error (rad)", ylabel="participation (share of the positive work)",
           title="participation against error (one dot per patient)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    paths.append(str(d / "participation_error.png"))
    _save(fig, paths[-1], rec)
    plt.close(fig)
    if fr is not None:
        paths.append(str(d / "front.png"))
        plot_front(fr, paths[-1], rec)
    if all(k in res[c] for c in controllers for k in PR.PATIENT_STATE):
        paths.append(str(d / "patient_state.png"))
        plot_patient_state(res, summary, controllers, paths[-1], rec, protocol)
    return paths


def _curve(rows, quartiles: bool):
    """A learning curve's line and band from per-trial summaries (:func:`_ms`, None where no value): the
    median and quartiles, or the mean ± sd; NaN where a trial has none."""
    pick = lambda k: np.array([np.nan if r is None else r[k] for r in rows])     # noqa: E731
    if quartiles:
        return pick("median"), pick("q1"), pick("q3")
    mean, sd = pick("mean"), pick("sd")
    return mean, mean - sd, mean + sd


def plot_patient_state(res: dict, summary: dict, controllers, path: str, rec: dict | None = None,
                       protocol: PR.Protocol | None = None) -> None:
    """``patient_state.png``: per controller over the trials, the patients' learned effort (mean ± sd), their
    residual capacity (median, quartiles) and the share of states at the capacity's cap (the mean over
    patients: most never reach it, so its median says nothing), the study's blocks marked (``protocol``)."""
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 3, figsize=(14, 4.2), constrained_layout=True)
    for ax, key in zip(axes, PR.PATIENT_STATE):
        ax.set_prop_cycle(color=_colors(len(controllers)))
        for c in controllers:
            rows = summary[c]["per_trial"][key]
            x = np.arange(1, len(rows) + 1)
            y, low, high = _curve(rows, key == "capacity")
            ax.plot(x, y, lw=1.2, label=c)
            if key != "capped":
                ax.fill_between(x, low, high, alpha=0.12)
        edge = 0
        for b in (protocol.blocks if protocol is not None else ())[:-1]:
            edge += b.trials
            ax.axvline(edge + 0.5, color="0.6", lw=0.8, ls="--")
        how = {"learned_effort": "mean ± sd", "capacity": "median, quartiles"}.get(key, "mean")
        ax.set(xlabel="trial", ylabel=_with_unit(*PR.PATIENT_STATE[key]),
               title=f"{PR.PATIENT_STATE[key][0]} ({how})")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    _save(fig, path, rec)
    plt.close(fig)


def _colors(n: int) -> list:
    """``n`` colours: matplotlib's ten (``tab10``) up to ten, ``tab20``'s twenty beyond (repeating past 20)."""
    import matplotlib
    cmap = matplotlib.colormaps["tab10" if n <= 10 else "tab20"]
    return [cmap(i % cmap.N) for i in range(n)]


def plot_front(fr: dict, path: str, rec: dict | None = None) -> None:
    """``front.png``: mean work share and mean torque participation against mean in-training RMS error, a
    point per variant (its value beside it), a line per controller (:func:`front`)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5), constrained_layout=True)
    for ax, key in zip(axes, ("work_share", "participation")):
        ax.set_prop_cycle(color=_colors(len(fr)))
        for c, pts in fr.items():
            ok = [p for p in pts if p["training_error"] is not None and p[key] is not None]
            x, y = [p["training_error"] for p in ok], [p[key] for p in ok]
            ax.plot(x, y, marker="o", ms=4, label=c)
            for p, xi, yi in zip(ok, x, y):
                if p["value"] is not None:
                    ax.annotate(f"{p['value']:g}", (xi, yi), fontsize=7, xytext=(3, 3), textcoords="offset points")
        ax.set(xlabel="in-training RMS error (rad), mean over patients", ylabel=f"{_label(key)}, mean over patients",
               title=f"{METRICS[key][0]} against error: the front")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    _save(fig, path, rec)
    plt.close(fig)


def _finite_json(x):
    """``x`` (nested dicts, lists, tuples, numbers) with every non-finite float as None (JSON has no NaN)."""
    if isinstance(x, dict):
        return {k: _finite_json(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_finite_json(v) for v in x]
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x


def to_json(res: dict, summary: dict, meta: dict) -> dict:
    clean = lambda a: [[None if not math.isfinite(x) else x for x in row] for row in a.tolist()]
    return _finite_json(meta) | {"classes": res["classes"], "patient_seeds": res.get("seeds"), "controllers": summary,
                   "patients_metrics": {c: {k: clean(res[c][k]) for k in res[c]} for c in summary}}


# -- the reproducibility record ------------------------------------------------------------------

#: the project's Python packages, whose installed versions the record names (importlib.metadata)
PROJECT_PACKAGES = ("aan_core", "rehab_runtime", "aan_controller", "robot_sim_node", "patient_emulator",
                    "rehab_bag", "rehab_bringup", "rehab_bench", "rehab_cli")
#: the libraries a result depends on
LIBRARIES = ("numpy", "scipy", "pyyaml", "matplotlib", "dask", "distributed")


def _git(args, cwd) -> str | None:
    """``git ARGS`` in ``cwd``: its output, or None where there is no git or no repository."""
    try:
        done = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _sha256(path) -> str | None:
    if path is None:
        return None
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 16), b""):
            h.update(block)
    return h.hexdigest()


def record(cohort_file, seed: int, argv, controllers_file=None, protocol_file=None, seeds=None,
           reference: str | None = None, sweep=(), match_error: float | None = None) -> dict:
    """What a reader needs to run the benchmark again: the project's git ``commit`` (HEAD of the checkout
    this module is in, where that checkout is the project's; else None) and whether its sources differ
    from it (``dirty``: a tracked file changed, or a file under ``src/`` git does not track, e.g. a law
    module of one's own; None without git), the ``package_versions`` of Python, the libraries and the
    project's packages (None: not installed), the SHA-256 of the cohort file, of the controllers file (the
    shipped one when none is given) and of the protocol's file (None: no protocol), the ``seed``, the
    cohort ``seeds`` drawn (default ``[seed]``), the paired comparison's ``reference`` (None: one
    controller), the ``sweep`` (:func:`sweep_variants`' records), ``match_error`` (rad; None: not asked) and
    the command's ``argv``."""
    here = Path(__file__).resolve().parent
    top = _git(["rev-parse", "--show-toplevel"], here)
    # a checkout that holds this package's own package.xml is the project's (not some repository around an install)
    ours = top is not None and (Path(top) / "src" / "aan_core" / "package.xml").is_file()
    commit = _git(["rev-parse", "HEAD"], here) if ours else None
    status = None
    if commit:
        tracked = _git(["status", "--porcelain", "--untracked-files=no"], here)
        untracked = _git(["status", "--porcelain", "--untracked-files=normal", "--", "src"], top)
        status = None if tracked is None or untracked is None else tracked + untracked
    versions = {"python": platform.python_version(), "numpy": np.__version__}
    versions |= {d: _version(d) for d in LIBRARIES if d != "numpy"}
    versions |= {d: _version(d) for d in PROJECT_PACKAGES}
    return {"commit": commit, "dirty": None if status is None else bool(status), "package_versions": versions,
            "cohort_file": str(Path(cohort_file).resolve()), "cohort_file_sha256": _sha256(cohort_file),
            "controllers_file_sha256": _sha256(controllers_file or CONTROLLERS_FILE),
            "protocol_file": None if protocol_file is None else str(Path(protocol_file).resolve()),
            "protocol_file_sha256": _sha256(protocol_file), "seed": seed,
            "seeds": list(seeds) if seeds is not None else [seed], "reference": reference, "sweep": list(sweep),
            "match_error": match_error, "argv": list(argv)}


def _footer(rec: dict) -> str:
    commit = (rec["commit"] or "unknown")[:12] + (" (dirty)" if rec["dirty"] else "")
    seeds = rec.get("seeds") or [rec["seed"]]
    seed = f"seeds {seeds[0]}-{seeds[-1]}" if len(seeds) > 1 else f"seed {rec['seed']}"
    return (f"rehab benchmark {' '.join(rec['argv'])} | commit {commit} | {seed} | cohort sha256 "
            f"{(rec['cohort_file_sha256'] or '?')[:16]} | numpy {rec['package_versions']['numpy']}")


def _save(fig, path: str, rec: dict | None) -> None:
    """Save a figure, the record in its PNG metadata (``Description``, JSON) and in a footer line."""
    meta = {}
    if rec is not None:
        fig.get_layout_engine().set(rect=(0.0, 0.03, 1.0, 0.97))   # room for the footer below the axes
        fig.text(0.005, 0.004, _footer(rec), fontsize=6, color="0.35", ha="left", va="bottom")
        meta = {"Description": json.dumps(rec, sort_keys=True), "Software": "rehab benchmark"}
    fig.savefig(path, dpi=120, metadata=meta)


# -- the command ---------------------------------------------------------------------------------

def export(cohort: Cohort, seed: int, index: int, controller: str, overrides: dict, trials: int | None,
           out: str) -> str:
    """Write patient ``index`` under ``controller`` (its parameter changes ``overrides``) as a parameter
    file (``./rehab session FILE`` runs it in the graph); returns its class."""
    over = dict(overrides)
    if trials is not None:
        over["trials"] = trials
    cls, sc = cohort.patient(seed, index, over)
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    again = f" --trials {trials}" if trials is not None else ""
    text = (f"# {cohort.name} patient {index} (class {cls}) under {controller}, written by: ./rehab benchmark "
            f"{cohort.name} --seed {seed} --export {index} --controllers {controller}{again} --out FILE\n")
    Path(out).write_text(text + yaml.safe_dump(sc.to_param_file(), sort_keys=True))
    return cls


def _positive(text):
    v = int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {v}")
    return v


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="rehab benchmark", description="AAN controllers compared on a cohort of "
                                 "virtual patients")
    ap.add_argument("cohort", help=f"a cohort ({', '.join(COHORTS)}) or a cohort file")
    ap.add_argument("--controllers", default=None,
                    help="comma-separated names of the controllers file, or all; default: the file's default list "
                         f"(shipped: {', '.join(DEFAULT_CONTROLLERS)} of {', '.join(CONTROLLERS)})")
    ap.add_argument("--controllers-file", metavar="FILE", default=None,
                    help="a YAML file of controllers (name, law, parameters; docs/laws.md); default: the shipped one")
    ap.add_argument("--patients", type=_positive, default=100)
    ap.add_argument("--trials", type=_positive, default=None, help="default: the task's")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--chunk", type=_positive, default=250, help="patients per task (batch)")
    ap.add_argument("--scheduler", default="local",
                    help="local (a Dask LocalCluster, the default), none (this process) or a scheduler address")
    ap.add_argument("--workers", type=_positive, default=None, help="LocalCluster worker processes (default: cores)")
    ap.add_argument("--json", metavar="OUT")
    ap.add_argument("--plot", metavar="DIR")
    ap.add_argument("--protocol", metavar="NAME|FILE", default=None,
                    help=f"a study of blocks (baseline, training, probe, retention; shipped: {', '.join(PR.PROTOCOLS)}) "
                         "or a protocol file; default: every trial under the controller")
    ap.add_argument("--learner", choices=PR.LEARNERS, default="per_trial",
                    help="the patients' learner: per_trial (the cohort's model, the default) or per_phase (the "
                         "one-state law per phase of the movement)")
    ap.add_argument("--seeds", type=_positive, default=1, metavar="N",
                    help="draw the cohort N times, seeds S..S+N-1 (S: --seed), and pool the patients (default 1)")
    ap.add_argument("--reference", metavar="NAME", default=None,
                    help="the controller the others are compared with, paired by patient (default: fixed if run, "
                         "else the first)")
    ap.add_argument("--sweep", metavar="NAME[:PARAM]=V1,V2,...", action="append", default=[],
                    help="run controller NAME once per value of its main gain (fixed: K = V I; error-based: g_R; "
                         "minimal: r*; proposed: gamma) or of PARAM, as variants NAME@V (repeatable)")
    ap.add_argument("--match-error", type=float, metavar="E", default=None,
                    help="with --sweep: per swept controller the value whose mean in-training RMS error is nearest "
                         "E rad (chosen on the first seed when --seeds >= 2), and the paired comparison there")
    ap.add_argument("--resamples", type=_positive, default=9999, help="bootstrap resamples per interval (9999)")
    ap.add_argument("--export", type=int, metavar="INDEX", help="write patient INDEX's scenario (--out) and stop")
    ap.add_argument("--out", metavar="FILE", help="with --export: the parameter file to write")
    return ap


def _selection(a) -> tuple[dict, list[dict], str | None]:
    """The command's controllers (with ``--sweep``, its variants: :func:`sweep_variants`), the sweeps'
    records and the reference (None: one controller); ValueError in one line for a bad choice."""
    known, default = load_controllers(a.controllers_file)
    names = (list(known) if a.controllers == "all" else list(default) if a.controllers is None
             else [c.strip() for c in a.controllers.split(",")])
    bad = [c for c in names if c not in known]
    if bad or not names:
        raise ValueError(f"unknown controller(s) {', '.join(bad) or '(none)'}; known: {', '.join(known)}")
    controllers, records = sweep_variants(known, {c: known[c] for c in names}, a.sweep)
    if a.match_error is not None and (not records or not a.match_error > 0 or not math.isfinite(a.match_error)
                                      or len(controllers) < 2):
        raise ValueError("--match-error E needs --sweep, two controllers or more and an error E > 0 (rad)")
    ref = a.reference or default_reference(controllers, known)
    if ref not in controllers:
        swept = next((r for r in records if r["controller"] == ref), None)
        raise ValueError(f"reference {ref!r} is swept: name one of its variants ({', '.join(swept['variants'])})"
                         if swept else f"reference {ref!r} is not among the controllers run ({', '.join(controllers)})")
    return controllers, records, ref if len(controllers) > 1 else None


def _study(a, cohort) -> tuple[PR.Protocol | None, int]:
    """The command's protocol (None: every trial under the controller) and its trials; ValueError in one line
    for flags that do not go together."""
    proto = None
    if a.protocol is not None:
        if a.trials is not None:
            raise ValueError("--trials is the study's without --protocol; a protocol's blocks give their trials")
        proto = PR.load_protocol(a.protocol)
    elif a.learner != "per_trial":
        proto = PR.training_only(a.trials or cohort.base.trials)
    trials = proto.trials if proto is not None else a.trials or cohort.base.trials
    P.BY_NAME["trials"].validate(trials)
    if a.export is not None and proto is not None:
        raise ValueError("--export writes one patient's scenario: it takes neither --protocol nor --learner "
                         "per_phase (a scenario has no blocks, and per_phase is not a patient.adaptation.model yet)")
    if a.export is not None and (a.sweep or a.seeds > 1):
        raise ValueError("--export writes one patient under one controller: it takes neither --sweep nor --seeds")
    return proto, trials


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    a = _parser().parse_args(argv)
    a.argv = argv
    a.seed_list = list(range(a.seed, a.seed + a.seeds))
    try:
        controllers, records, reference = _selection(a)
        cohort = load_cohort(a.cohort)
        proto, trials = _study(a, cohort)
        if a.export is not None:
            if not a.out or len(controllers) != 1:
                raise ValueError("--export INDEX needs --out FILE and one controller (--controllers NAME)")
            (name, over), = controllers.items()
            cls = export(cohort, a.seed, a.export, name, over, a.trials, a.out)
            print(f"wrote {a.out}: patient {a.export} of {cohort.name} (class {cls}) under {name}")
            return 0
        seeds = f"seeds {a.seed}-{a.seed_list[-1]}" if a.seeds > 1 else f"seed {a.seed}"
        print(f"benchmark: {cohort.name} cohort, {a.patients} patients x {len(controllers)} controllers x "
              f"{trials} trials, {seeds}, scheduler {a.scheduler}", file=sys.stderr)
        t0 = time.perf_counter()
        res = run(cohort, controllers, a.patients, trials, a.seed_list if a.seeds > 1 else a.seed, a.chunk,
                  a.scheduler, a.workers, protocol=proto, learner=a.learner)
        a.tuned = _tune(a, cohort, controllers, res, records, trials, proto) if a.match_error is not None else None
        wall = time.perf_counter() - t0
    except (ScenarioError, ValueError, DivergenceError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\nerror: stopped by SIGINT (nothing written)", file=sys.stderr)
        return 130
    except OSError as e:
        print(f"error: Dask scheduler {a.scheduler!r}: {e}", file=sys.stderr)
        return 2
    try:
        return _report(a, cohort, controllers, res, trials, wall, proto, records, reference)
    except OSError as e:
        print(f"error: cannot write the results: {e}", file=sys.stderr)
        return 2


def _tune(a, cohort, controllers, res, records, trials, proto) -> list[dict]:
    """``--match-error``: each swept controller tuned to the error on the calibration cohort
    (:func:`tune_to_error`), its tuned variant added to ``controllers`` and ``res``; the progress on stderr."""
    known = load_controllers(a.controllers_file)[0]
    seeds = a.seed_list if a.seeds > 1 else [a.seed]

    made = {}

    def run_variant(r, v, calibration_only):
        name, over = variant(r["controller"], known[r["controller"]], r["parameter"], v)
        which = seeds[:1] if calibration_only and len(seeds) > 1 else seeds
        print(f"benchmark: tuning {r['controller']} to {a.match_error:g} rad: {name} on seed(s) "
              f"{', '.join(map(str, which))}", file=sys.stderr)
        got = run(cohort, {name: over}, a.patients, trials, which if len(which) > 1 else which[0], a.chunk,
                  a.scheduler, a.workers, stream=None, protocol=proto, learner=a.learner)
        made[name] = over
        return name, got[name]
    tuned = tune_to_error(res, records, a.match_error, run_variant, proto)
    for t in tuned:                                 # the tuned variants join the run; the steps do not
        if t["variant"] is not None and t["variant"] not in controllers:
            controllers[t["variant"]] = made[t["variant"]]
    return tuned


def _analyse(a, res, summary, controllers, proto, records, reference) -> dict:
    """The comparison's parts of the report: ``paired`` (:func:`paired_comparison`; None with one
    controller), ``front`` (:func:`front`; None without a sweep), ``matched`` (:func:`match_error`; None
    without ``--match-error``)."""
    out = {"paired": None, "front": None, "matched": None}
    if reference is not None:
        out["paired"] = paired_comparison(res, controllers, reference, a.seed, proto, a.resamples)
    if records:
        out["front"] = front(summary, records)
    if a.match_error is not None:
        out["matched"] = match_error(res, records, controllers, reference, a.match_error, a.seed, proto, a.resamples)
        out["matched"]["tuned"] = a.tuned
    return out


def _report(a, cohort, controllers, res, trials, wall, proto=None, records=(), reference=None) -> int:
    summary = summarise(res, controllers, proto)
    names = sorted(set(res["classes"]))
    counts = {n: res["classes"].count(n) for n in names}
    total = len(res["classes"])
    study = ("" if proto is None else
             f" (protocol {proto.name}: {', '.join(f'{b.name} {b.trials}' for b in proto.blocks)}; learner {a.learner})")
    over = "the trials" if proto is None else "the training trials"
    who = (f"{a.patients} patients" if a.seeds == 1 else
           f"{total} patients ({a.seeds} seeds {a.seed}-{a.seed_list[-1]} x {a.patients}, pooled)")
    print(f"{cohort.name}: {who} ({', '.join(f'{n} {k}' for n, k in counts.items())}), {trials} "
          f"trials{study}; mean ± sd over patients of each patient's mean over {over} (participation, work "
          f"share: median [q1, q3]); {wall:.1f} s ({total * len(controllers) * trials / wall:.0f} patient-trials/s)")
    print(table(summary, names))
    parts = _analyse(a, res, summary, controllers, proto, records, reference)
    if parts["paired"] is not None:
        print("\n".join(paired_lines(parts["paired"])))
    if parts["front"] is not None:
        print("\n".join(front_lines(parts["front"], parts["matched"])))
    for c in controllers:
        bad = int(np.sum(np.any(res[c]["fault"] > 0, axis=1)))
        if bad:
            print(f"warning: {c}: {bad} of {total} patients have a faulted trial (the velocity limit latched, or "
                  f"a command at limits.command_torque): their numbers are in the means above", file=sys.stderr)
    rec = record(cohort_path(a.cohort), a.seed, a.argv, a.controllers_file,
                 PR.protocol_path(a.protocol) if a.protocol is not None else None, a.seed_list, reference,
                 records, a.match_error)
    meta = {"cohort": cohort.name, "seed": a.seed, "seeds": a.seed_list, "patients": a.patients, "trials": trials,
            "scheduler": a.scheduler, "chunk": a.chunk, "wall_s": wall, "class_counts": counts, "record": rec,
            "reference": reference, "sweep": list(records)} | parts
    if proto is not None:
        meta |= {"protocol": proto.to_json(), "learner": a.learner, "rankings": rankings(summary)}
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(to_json(res, summary, meta), indent=1))
        print(f"wrote {a.json}")
    if a.plot:
        for p in plot(res, summary, controllers, a.plot, rec, parts["front"], proto):
            print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
