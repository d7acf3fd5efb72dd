"""``./rehab bench graph``: steps per second and real-time factor of the node graph in each process
layout, beside a bare rclpy ring of the same shape (ring_bench: same topics and messages, empty
callbacks) measured in the same run; the cost of recording, beside the cost of one more process
that subscribes to every topic and does nothing (ring + sink: the middleware's share); and
real-time mode at 500 Hz.

Figures are side by side in one run because these machines are shared and noisy: quote the ratios.
Each round runs every layout's ring and graph back to back; a ratio is the median over rounds of
the ratios within a round (paired: a slow patch of the machine slows both sides of a pair), with
its range over rounds.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import tempfile
from pathlib import Path

from rehab_bringup import session
from rehab_bringup.processes import executable, terminate
from rehab_runtime import domains

RING_LAYOUTS = {
    "single": [["--nodes", "plant,observer,controller,patient"]],
    "sides": [["--nodes", "plant,patient"], ["--nodes", "observer,controller"]],
    "nodes": [["--nodes", "plant"], ["--nodes", "observer"], ["--nodes", "controller"], ["--nodes", "patient"]],
}


def run_ring(layout: str, steps: int, timeout: float = 300.0, sink: bool = False) -> dict:
    """The bare ring in ``layout`` (its own domain): the plant's ``{"ring_steps", "seconds",
    "steps_per_s"}`` and every process's ``"exit_codes"``; ``sink``: plus a process subscribed to
    every topic with empty callbacks, as the recorder is. RuntimeError if a process failed."""
    exe = executable("rehab_bench", "ring_bench")
    dom = domains.allocate_domain()
    logs = tempfile.TemporaryDirectory(prefix="rehab-ring-log-")
    try:
        env = session.session_env(dom, logs.name)
        layout_args = RING_LAYOUTS[layout] + ([["--nodes", "sink"]] if sink else [])
        ros = ["--ros-args", "-p", f"steps:={steps}", "-p", f"state_subscribers:={4 if sink else 3}",
               "-p", f"timeout:={float(timeout)}"]
        procs = [subprocess.Popen([exe, *args, *ros], env=env, pass_fds=(domains.domain_lock_fd(dom),),
                                  stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
                 for args in layout_args]
        outs = []
        try:
            for p in procs:
                outs.append(p.communicate(timeout=timeout)[0])
        finally:
            terminate(procs)
        codes = [p.returncode for p in procs]
        results = [json.loads(line) for line in "".join(outs).splitlines() if line.startswith("{")]
        if any(codes) or len(results) != 1:
            raise RuntimeError(f"ring {layout}: exit codes {codes}, {len(results)} results printed (one expected)")
        return results[0] | {"exit_codes": codes}
    finally:
        domains.release_domain(dom)
        logs.cleanup()


def run_graph(layout: str, scenario: str, over: dict, bag: str | None = None, mode: str = "lockstep") -> dict:
    res = session.run_session(scenario, layout=layout, overrides=over, bag=bag, quiet=True, mode=mode,
                              timeout=600)
    end = res["session_end"] | res["nodes"]["/robot_sim"]
    return {"steps_per_s": end["steps"] / end["run_wall_s"], **end}


def paired(num: list, den: list) -> dict:
    """Median, min and max over rounds of ``num[k] / den[k]`` (both measured in round k)."""
    rs = [x / y for x, y in zip(num, den)]
    return {"median": statistics.median(rs), "min": min(rs), "max": max(rs)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab bench graph", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-3.3", help="observer in the loop: the full ring")
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run (dt = 1 ms)")
    ap.add_argument("--repeat", type=int, default=5, help="rounds (default 5)")
    ap.add_argument("--layouts", default="single,sides,nodes")
    ap.add_argument("--no-recorder", action="store_true", help="skip the with-recorder column")
    ap.add_argument("--realtime-seconds", type=float, default=20.0, help="0 skips the 500 Hz real-time run")
    ap.add_argument("--realtime-layout", default="sides")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    session.stop_on_sigterm()       # a killed benchmark still stops its sessions' processes
    dt = 1e-3
    over = {"dt": dt, "trial_period": a.seconds / 2, "trials": 2, "metrics.sample_period": 0.01}
    steps = int(round(a.seconds / dt)) + 2
    layouts = [x.strip() for x in a.layouts.split(",") if x.strip()]
    record = not a.no_recorder and session.recorder_available()
    cols = ["ring", "graph"] + (["ring+sink", "graph+bag"] if record else [])
    runs: dict = {lay: {c: [] for c in cols} for lay in layouts}
    bags = tempfile.TemporaryDirectory(prefix="rehab-bench-bags-")    # removed at exit, even on error
    bagdir = Path(bags.name)
    print(f"bench graph: {a.scenario}, dt = 1 ms, {steps} steps per run, {a.repeat} rounds, "
          f"layouts {', '.join(layouts)} (interleaved)", flush=True)
    for r in range(a.repeat):
        for lay in layouts:
            runs[lay]["ring"].append(run_ring(lay, steps)["steps_per_s"])
            runs[lay]["graph"].append(run_graph(lay, a.scenario, over)["steps_per_s"])
            if record:
                runs[lay]["ring+sink"].append(run_ring(lay, steps, sink=True)["steps_per_s"])
                bag = str(bagdir / f"{lay}-{r}.mcap")
                runs[lay]["graph+bag"].append(run_graph(lay, a.scenario, over, bag=bag)["steps_per_s"])
                os.remove(bag)
            print(f"  round {r + 1}: {lay:6s} " + "  ".join(f"{c} {runs[lay][c][-1]:7.0f}" for c in cols)
                  + " steps/s", flush=True)
    out = {"scenario": a.scenario, "dt": dt, "steps": steps, "repeat": a.repeat, "layouts": {}}
    print(f"\n{'layout':8s} {'ring steps/s':>12s} {'graph steps/s':>13s} {'RTF':>6s} {'graph/ring':>16s}"
          + (f" {'+bag steps/s':>12s} {'bag ratio':>16s} {'sink ratio':>16s}" if record else ""))
    for lay in layouts:
        r = runs[lay]
        med = {c: statistics.median(r[c]) for c in cols}
        ratio = {"graph_over_ring": paired(r["graph"], r["ring"])}
        if record:
            ratio |= {"recording_ratio": paired(r["graph+bag"], r["graph"]), "sink_ratio": paired(r["ring+sink"], r["ring"])}
        row = {"ring_steps_per_s": med["ring"], "graph_steps_per_s": med["graph"], "real_time_factor": med["graph"] * dt,
               **{k: v["median"] for k, v in ratio.items()}, "ratio_ranges": ratio, "runs": r}
        show = lambda k: f"{ratio[k]['median']:.2f} ({ratio[k]['min']:.2f}-{ratio[k]['max']:.2f})"
        line = (f"{lay:8s} {med['ring']:12.0f} {med['graph']:13.0f} {med['graph'] * dt:6.2f} "
                f"{show('graph_over_ring'):>16s}")
        if record:
            row |= {"recorded_steps_per_s": med["graph+bag"], "ring_with_sink_steps_per_s": med["ring+sink"]}
            line += f" {med['graph+bag']:12.0f} {show('recording_ratio'):>16s} {show('sink_ratio'):>16s}"
        out["layouts"][lay] = row
        print(line)
    print("(ratios: median over rounds of the ratio within each round, and its range)")
    if a.realtime_seconds > 0:
        rt_over = {"dt": 2e-3, "trial_period": a.realtime_seconds, "trials": 1, "metrics.sample_period": 0.01}
        print(f"\nreal time: 500 Hz for {a.realtime_seconds:g} s, layout {a.realtime_layout}", flush=True)
        end = run_graph(a.realtime_layout, a.scenario, rt_over, mode="realtime")
        rt = {k: end[k] for k in ("steps", "missed", "missed_fraction", "stale_steps", "latency_ms_p50",
                                  "latency_ms_p99", "latency_samples", "run_wall_s")}
        out["realtime"] = rt | {"rate_hz": 500, "layout": a.realtime_layout}
        print(f"  missed deadlines {rt['missed']}/{rt['steps']} = {100 * rt['missed_fraction']:.2f} %, "
              f"stale steps {rt['stale_steps']}, state->command latency p50 {rt['latency_ms_p50']:.3f} ms, "
              f"p99 {rt['latency_ms_p99']:.3f} ms ({rt['latency_samples']} samples), "
              f"wall {rt['run_wall_s']:.1f} s")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
