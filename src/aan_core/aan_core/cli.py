"""Command line of the ROS-free core: ``offline``, ``sweep``, ``validate`` and ``bench offline`` (see ./rehab)."""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from . import batch, plain, report, scenario, validation
from .laws import LawError
from .offline import simulate
from .robot_sim import DivergenceError


def unwritable(path: str) -> str | None:
    """Why a result file ``path`` cannot be written (it is a directory, its directory cannot be made or
    is not writable), or None: asked before the work, so that its results are never lost at its end."""
    p = Path(path)
    if p.is_dir():
        return "is a directory (give a file)"
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        return f"its directory cannot be made ({e.strerror or e})"
    if not os.access(p.parent, os.W_OK):
        return f"its directory {p.parent} is not writable"
    return None


def _write_json(obj: dict, path: str | None) -> None:
    if path:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(obj, indent=2) + "\n")
        print(f"wrote {path}")


def parse_overrides(items) -> dict:
    """``["trials=2", "initial.q=[1.0, 0.5]"]`` → ``{"trials": 2, "initial.q": [1.0, 0.5]}`` (YAML values)."""
    out = {}
    for text in items or ():
        key, eq, val = text.partition("=")
        if not eq or not key:
            raise scenario.ScenarioError(f"--set expects NAME=VALUE, got {text!r}")
        out[key.strip()] = scenario.load_yaml(val, f"--set {key.strip()}")
    return out


def cmd_offline(a) -> int:
    sc = scenario.load(a.scenario, parse_overrides(a.set))
    t0 = time.perf_counter()
    res = simulate(sc, traces=bool(a.plot), continuous=a.continuous)
    elapsed = time.perf_counter() - t0
    summary = res.to_json("offline-continuous" if a.continuous else "offline")
    print(report.table(summary))
    print(f"({sc.trials} trials, {sc.total_ticks} ticks in {elapsed:.2f} s)")
    _write_json(summary, a.json)
    if a.plot:
        for p in report.figures(res.traces, sc.name, a.plot, sc.trials):
            print(f"wrote {p}")
    why = report.fault(summary)
    if why:
        print(f"error: {why}", file=sys.stderr)
        return 1
    return 0


def _parse_axis(text: str):
    key, _, vals = text.partition("=")
    if not vals:
        raise SystemExit(f"--set expects NAME=V1,V2,..., got {text!r}")
    out = []
    for v in vals.split(","):
        v = v.strip()
        try:
            out.append(int(v) if v.lstrip("-").isdigit() and key == "trials" else float(v))
        except ValueError:
            out.append(v)
    return key, out


def cmd_sweep(a) -> int:
    runs = []
    for name in a.scenarios:
        base = scenario.load(name)
        axes = dict(_parse_axis(s) for s in a.set) if a.set else {}
        runs += batch.grid(base, axes) if axes else [base]
    t0 = time.perf_counter()
    results = batch.sweep(runs, batch_size=a.batch_size)
    elapsed = time.perf_counter() - t0
    rows = [r.to_json() | {"scenario": r.scenario.name} for r in results]
    print(f"{'run':<60} {'q_e1(T) last':>12} {'mean K11 last':>14} {'cost last':>10}")
    for r in rows:
        t = r["trials"][-1]
        print(f"{r['scenario'][:60]:<60} {t['tracking_error'][0]:12.4f} {t['mean_stiffness'][0][0]:14.3f} "
              f"{t['cost']:10.2f}")
    print(f"{len(runs)} runs in {elapsed:.1f} s")
    _write_json({"runs": rows, "wall_time_s": elapsed}, a.json)
    faulted = [(r["scenario"], why) for r in rows if (why := report.fault(r))]
    for name, why in faulted[:5]:
        print(f"error: {name}: {why}", file=sys.stderr)
    if faulted:
        print(f"error: {len(faulted)} of {len(rows)} runs have a faulted trial (above)", file=sys.stderr)
        return 1
    return 0


def cmd_bench_offline(a) -> int:
    sc = scenario.load("paper-3.1a")
    steps = sc.total_ticks
    one = []
    for _ in range(a.repeat):
        t0 = time.perf_counter()
        simulate(sc)
        one.append(time.perf_counter() - t0)
    t0 = time.perf_counter()
    plain.plain_run(sc)
    t_plain = time.perf_counter() - t0
    runs = batch.grid(sc, {"controller.gamma": [0.005 + 0.045 * i / 39 for i in range(40)],
                           "interaction_factor.initial": [0.2 + 0.6 * i / (a.batch // 40 - 1 or 1)
                                                          for i in range(a.batch // 40)]})[:a.batch]
    t0 = time.perf_counter()
    batch.simulate_batch(runs)
    t_batch = time.perf_counter() - t0
    best = min(one)
    fig = {
        "experiment": "paper-3.1a (4 trials, dt = 1 ms)", "ticks": steps,
        "single_run_s": best, "single_run_s_all": one,
        "plain_loop_s": t_plain, "batch_runs": len(runs), "batch_s": t_batch,
        "batch_runs_per_s": len(runs) / t_batch, "plain_runs_per_s": 1.0 / t_plain,
        "single_runs_per_s": 1.0 / best,
        "batch_vs_plain": (len(runs) / t_batch) * t_plain,
        "batch_vs_single": (len(runs) / t_batch) * best,
        "single_vs_plain": t_plain / best,
    }
    print(f"one experiment ({steps} ticks): {best:.3f} s (best of {a.repeat}; target < 0.5 s)")
    print(f"plain per-step numpy loop:       {t_plain:.3f} s per run")
    print(f"batch of {len(runs)} runs:            {t_batch:.2f} s = {fig['batch_runs_per_s']:.1f} runs/s")
    print(f"throughput ratios (same run): batch/plain {fig['batch_vs_plain']:.0f}x (target >= 50x), "
          f"batch/single {fig['batch_vs_single']:.1f}x, single/plain {fig['single_vs_plain']:.1f}x")
    _write_json(fig, a.json)
    return 0


def cmd_validate(a) -> int:
    if a.json and (why := unwritable(a.json)):     # checked before the figures are computed
        print(f"error: cannot write {a.json}: {why}", file=sys.stderr)
        return 2
    try:
        res = validation.validate()
        print(validation.report(res))
        _write_json(validation.to_json(res), a.json)
    except OSError as e:
        print(f"error: cannot write {a.json}: {' '.join(str(e).split())[:200]}", file=sys.stderr)
        return 2
    return 0


def _one_line_error(message: str):
    # the validate command's bad input: one line and exit 2, without argparse's usage block
    print(f"error: {message}", file=sys.stderr)
    raise SystemExit(2)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab", description="Offline runs of the AAN core")
    sub = ap.add_subparsers(dest="cmd", required=True)
    o = sub.add_parser("offline", help="run a scenario without the graph and print the per-trial table")
    o.add_argument("scenario", help=f"preset ({', '.join(scenario.PRESETS)}) or a parameter-file path")
    o.add_argument("--json", metavar="OUT")
    o.add_argument("--plot", metavar="DIR")
    o.add_argument("--set", action="append", metavar="NAME=VALUE",
                   help="override one scenario parameter (repeatable), e.g. --set trials=2")
    o.add_argument("--continuous", action="store_true",
                   help="evaluate the controller at every RK4 stage (ode4 on a continuous model)")
    o.set_defaults(func=cmd_offline)
    s = sub.add_parser("sweep", help="batched runs over scenarios and a parameter grid")
    s.add_argument("scenarios", nargs="+")
    s.add_argument("--set", action="append", metavar="NAME=V1,V2", help="a grid axis (repeatable)")
    s.add_argument("--batch-size", type=int, default=1000)
    s.add_argument("--json", metavar="OUT")
    s.set_defaults(func=cmd_sweep)
    v = sub.add_parser("validate", help="the virtual patient's models beside their sources' results")
    v.add_argument("--json", metavar="OUT", help="write the checks' figures as JSON")
    v.set_defaults(func=cmd_validate)
    v.error = _one_line_error
    b = sub.add_parser("bench-offline", help="benchmark of the offline core")
    b.add_argument("--json", metavar="OUT")
    b.add_argument("--repeat", type=int, default=3)
    b.add_argument("--batch", type=int, default=1000)
    b.set_defaults(func=cmd_bench_offline)
    a, extra = ap.parse_known_args(argv)
    if extra:
        message = f"unrecognized arguments: {' '.join(extra)}"
        if a.cmd == "validate":
            _one_line_error(message)
        ap.error(message)
    try:
        return a.func(a)
    except (scenario.ScenarioError, DivergenceError, LawError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
