"""``./rehab perf cohort``: the AAN benchmark's figures (aan_core.benchmark).

1. The batch engine's throughput: patients x trials per second for batches of 1, 10, 100 and 1,000
   patients (one task each, in this process).
2. Dask's overhead: the same small job in this process and on a LocalCluster of 1 and 2 workers, in
   interleaved rounds (the cluster's start counted apart from the job).
3. The full job the issue names: ``--patients`` (1,000) x 4 controllers x ``--trials`` (10), once in this
   process and once on a LocalCluster of the machine's cores; the two results compared bit for bit.
4. A study's controllers side by side: 100 patients x the six controllers x ``--side-trials`` (2) training
   trials on one batch of plants (:func:`benchmark.run_side_by_side`) against each controller alone, in
   interleaved rounds in this process; the results compared bit for bit.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import numpy as np

from aan_core import benchmark
from aan_core.cohort import load_cohort

from .graph_rates import main_of, write_json


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return time.perf_counter() - t, out


def _local(workers: int):
    from dask.distributed import Client
    t0 = time.perf_counter()
    cluster = benchmark.local_cluster(workers)
    client = Client(cluster)
    return cluster, client, time.perf_counter() - t0


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab perf cohort", description=__doc__.splitlines()[0])
    ap.add_argument("--patients", type=int, default=1000)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--skip-full", action="store_true", help="no full job (section 3)")
    ap.add_argument("--side-trials", type=int, default=2, help="training trials of section 4 (0: skip it)")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    if a.patients < 1 or a.trials < 1 or a.repeat < 1 or a.side_trials < 0:
        ap.error("--patients, --trials and --repeat must be >= 1, --side-trials >= 0")
    stroke = load_cohort("stroke")
    cores = os.cpu_count() or 1
    out = {"cores": cores, "cohort": "stroke", "task": stroke.base.name, "ticks_per_trial": stroke.base.steps_per_trial + 1}
    print(f"{stroke.base.name}: {out['ticks_per_trial']} ticks per trial (dt = {stroke.base.dt * 1e3:g} ms); "
          f"{cores} cores")

    print("\n1. batch engine, one task in this process (minimal law, 1 trial, observer on):")
    rows = []
    for B in (1, 10, 100, 1000):
        t, _ = _timed(lambda: benchmark.run_chunk(stroke, 0, benchmark.CONTROLLERS["minimal"], 0, B, 1))
        rows.append({"batch": B, "s": t, "patient_trials_per_s": B / t})
        print(f"   {B:5d} patients: {t:6.2f} s = {B / t:7.1f} patient-trials/s ({B * out['ticks_per_trial'] / t:,.0f} "
              f"patient-ticks/s)")
    out["throughput"] = rows

    print(f"\n2. Dask overhead: 100 patients x 1 controller x 2 trials in chunks of 25, {a.repeat} interleaved rounds:")
    job = dict(controllers={"minimal": benchmark.CONTROLLERS["minimal"]}, patients=100, trials=2, seed=0, chunk=25, stream=None)
    times = {"in-process": [], "LocalCluster 1 worker": [], "LocalCluster 2 workers": []}
    starts = {}
    for _ in range(a.repeat):
        times["in-process"].append(_timed(lambda: benchmark.run(stroke, scheduler="none", **job))[0])
        for w in (1, 2):
            cluster, client, start = _local(w)
            try:
                starts.setdefault(w, []).append(start)
                times[f"LocalCluster {w} worker" + ("s" if w > 1 else "")].append(
                    _timed(lambda: benchmark.run(stroke, scheduler=cluster.scheduler_address, **job))[0])
            finally:
                client.close()
                cluster.close()
    base = times["in-process"]
    out["dask"] = {}
    for name, ts in times.items():
        ratio = [x / b for x, b in zip(ts, base)]
        out["dask"][name] = {"s": ts, "median_s": statistics.median(ts), "vs_in_process": statistics.median(ratio)}
        print(f"   {name:24s} {statistics.median(ts):6.2f} s (median), / in-process {statistics.median(ratio):.2f} "
              f"({min(ratio):.2f}-{max(ratio):.2f})")
    for w, s in starts.items():
        out["dask"][f"start_{w}_workers_s"] = statistics.median(s)
        print(f"   a LocalCluster of {w} worker(s) starts in {statistics.median(s):.2f} s (median)")

    if not a.skip_full:
        ctl = {c: benchmark.CONTROLLERS[c] for c in benchmark.DEFAULT_CONTROLLERS}
        full = dict(controllers=ctl, patients=a.patients, trials=a.trials, seed=0, chunk=250, stream=sys.stderr)
        print(f"\n3. the full job: {a.patients} patients x {len(ctl)} controllers x {a.trials} trials:")
        t_here, here = _timed(lambda: benchmark.run(stroke, scheduler="none", **full))
        print(f"   in this process:              {t_here:7.1f} s = {a.patients * len(ctl) * a.trials / t_here:6.1f} "
              f"patient-trials/s")
        t_dask, dask = _timed(lambda: benchmark.run(stroke, scheduler="local", workers=cores, **full))
        print(f"   on a LocalCluster of {cores} workers: {t_dask:7.1f} s = "
              f"{a.patients * len(ctl) * a.trials / t_dask:6.1f} patient-trials/s (its start included); "
              f"/ in-process {t_dask / t_here:.2f}")
        same = here["classes"] == dask["classes"] and all(
            np.array_equal(here[c][k], dask[c][k], equal_nan=True) for c in ctl for k in benchmark.METRICS)
        print(f"   the two results are {'equal to the bit' if same else 'DIFFERENT'}; target < 600 s")
        out["full"] = {"patients": a.patients, "controllers": ctl, "trials": a.trials, "in_process_s": t_here,
                       "local_cluster_s": t_dask, "workers": cores, "equal": same}
        if not same:
            write_json(a.json, out)
            return 1
    if a.side_trials and not _side_by_side(stroke, a.side_trials, a.repeat, out):
        write_json(a.json, out)
        return 1
    write_json(a.json, out)
    return 0


def _side_by_side(stroke, trials: int, repeat: int, out: dict) -> bool:
    """Section 4 into ``out["side_by_side"]``; False when the two results differ."""
    from aan_core import protocol as PR
    ctl, proto = dict(benchmark.CONTROLLERS), PR.training_only(trials)
    print(f"\n4. a study's {len(ctl)} controllers side by side: 100 patients x {trials} training trials, "
          f"{repeat} interleaved rounds in this process:")
    together, alone, same = [], [], True
    for _ in range(repeat):
        t, both = _timed(lambda: benchmark.run_side_by_side(stroke, 0, ctl, 0, 100, trials, proto))
        together.append(t)
        t = 0.0
        for name, c in ctl.items():
            dt, one = _timed(lambda: benchmark.run_side_by_side(stroke, 0, {name: c}, 0, 100, trials, proto))
            t += dt
            same = same and all(np.array_equal(both[name][k], one[name][k], equal_nan=True)
                                for k in (*benchmark.METRICS, *PR.PATIENT_STATE))
        alone.append(t)
    ratio = statistics.median([b / a for a, b in zip(alone, together)])
    runs = 100 * len(ctl) * trials
    print(f"   side by side   {statistics.median(together):7.2f} s (median) = {runs / statistics.median(together):6.1f} "
          f"patient-trials/s\n   one by one     {statistics.median(alone):7.2f} s (median) = "
          f"{runs / statistics.median(alone):6.1f} patient-trials/s\n   side by side / one by one {ratio:.2f} "
          f"({min(b / a for a, b in zip(alone, together)):.2f}-{max(b / a for a, b in zip(alone, together)):.2f}); "
          f"the results are {'equal to the bit' if same else 'DIFFERENT'}")
    out["side_by_side"] = {"patients": 100, "controllers": list(ctl), "trials": trials, "together_s": together,
                           "alone_s": alone, "ratio": ratio, "equal": same}
    return same


main = main_of(_main)

if __name__ == "__main__":
    raise SystemExit(main())
