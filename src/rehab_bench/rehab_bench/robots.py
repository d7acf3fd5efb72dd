"""``./rehab perf robots``: several robots on one machine, and one robot's graph split over two hosts.

- Robots: lockstep, the two-process layout, 1, 2 and 4 robots at once on one domain (``./rehab
  session --robot ...``, no bag): steps per second of each robot's graph (its plant's steps over its
  run's wall time) and of all of them together, beside one robot in the same round.
- Hosts: one robot's graph, lockstep, the two-process layout on one host and split over two
  (``--hosts``: network namespaces and a veth link, multicast discovery), side by side in each
  round; then real time at ``--rate`` on each, the plant's missed deadlines and its state → command
  latency (over the link, on two hosts).

Figures are side by side in one run because these machines are shared and noisy: quote the ratios
(median over rounds of the ratio within a round, and its range), with the ceiling beside them.
"""
from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rehab_bringup import hosts, session

from .graph_rates import main_of, paired, shown, write_json

NAMES = ("finger1", "finger2", "finger3", "finger4")


def robots_round(n: int, scenario: str, over: dict) -> dict:
    """``n`` robots at once: ``{"per_robot": [steps/s of each], "total": steps/s of all}``."""
    res = session.run_robots([(NAMES[k], scenario) for k in range(n)], layout="sides", overrides=over, quiet=True,
                             timeout=900)
    if res["errors"]:
        raise session.SessionError("; ".join(f"{k}: {v}" for k, v in res["errors"].items()))
    per = []
    for name, r in res["robots"].items():
        end = r["session_end"] | r["nodes"][f"/{name}/robot_sim"]
        per.append(end["steps"] / end["run_wall_s"])
    return {"per_robot": per, "total": sum(per)}


def one_robot(scenario: str, over: dict, on_hosts: str | None, mode: str = "lockstep") -> dict:
    """One robot's session, lockstep or real time, on one host or (``on_hosts``: its discovery) two,
    each in a process of its own, as ``./rehab session`` runs (a participant made in another network
    namespace after this process's own did not discover across the link: measured)."""
    with tempfile.TemporaryDirectory(prefix="rehab-bench-hosts-") as d:
        out = Path(d) / "session.json"
        cmd = [sys.executable, "-m", "rehab_bringup.session", scenario, "--layout", "sides", "--no-bag", "--mode", mode,
               "--json", str(out), *[x for k, v in over.items() for x in ("--set", f"{k}={_value(v)}")]]
        p = subprocess.Popen(cmd + (["--hosts", "--discovery", on_hosts] if on_hosts else []),
                             stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            _, stderr = p.communicate(timeout=900)
        except session.SessionError:        # Ctrl-C: the session got it too and takes its graph down
            p.wait()
            raise
        if not out.exists():
            raise session.SessionError(f"{'two hosts' if on_hosts else 'one host'}: "
                                       f"{(stderr.strip().splitlines() or ['exit ' + str(p.returncode)])[-1]}")
        res = json.loads(out.read_text())     # written on a failed real-time verdict too: its figures count
    end = res["session_end"] | res["nodes"]["/robot_sim"]
    return {"steps_per_s": end["steps"] / end["run_wall_s"], **end, "link": res.get("hosts", {}).get("link")}


def _value(v) -> str:
    return "[" + ",".join(str(x) for x in v) + "]" if isinstance(v, (list, tuple)) else str(v)


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab perf robots", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-3.3", help="observer in the loop: the full ring")
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run (dt = 1 ms)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds")
    ap.add_argument("--robots", default="1,2,4", help="how many robots at once, per row")
    ap.add_argument("--rate", type=float, default=500.0, help="the real-time rows' rate (Hz); 0 skips them")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    session.stop_on_signals()       # a killed benchmark still stops its sessions' processes
    dt = 1e-3
    over = {"dt": dt, "trial_period": a.seconds / 2, "trials": 2, "metrics.sample_period": 0.01}
    counts = [int(x) for x in a.robots.split(",") if x.strip()]
    if not counts or any(not 1 <= n <= len(NAMES) for n in counts):
        ap.error(f"--robots: each between 1 and {len(NAMES)}")
    if a.repeat < 1 or a.seconds <= 0:
        ap.error("--repeat is at least 1 and --seconds more than 0")
    why = hosts.unavailable()
    out = {"scenario": a.scenario, "dt": dt, "seconds": a.seconds, "repeat": a.repeat, "robots": {}, "hosts": {}}
    print(f"bench robots: {a.scenario}, lockstep, two-process layout, {a.seconds:g} s simulated per run, "
          f"{a.repeat} rounds (interleaved)" + (f"; two hosts: not measured ({why})" if why else ""), flush=True)
    runs = {n: {"per_robot": [], "total": []} for n in counts}
    link = {"one host": [], "two hosts": []}
    for r in range(a.repeat):
        for n in counts:
            got = robots_round(n, a.scenario, over)
            runs[n]["per_robot"].append(statistics.median(got["per_robot"]))
            runs[n]["total"].append(got["total"])
            print(f"  round {r + 1}: {n} robot(s): {got['total']:7.0f} steps/s in all, per robot "
                  + ", ".join(f"{x:.0f}" for x in got["per_robot"]), flush=True)
        if why is None:
            link["one host"].append(one_robot(a.scenario, over, None)["steps_per_s"])
            link["two hosts"].append(one_robot(a.scenario, over, "multicast")["steps_per_s"])
            print(f"  round {r + 1}: one robot on one host {link['one host'][-1]:7.0f}, on two hosts "
                  f"{link['two hosts'][-1]:7.0f} steps/s", flush=True)
    base = counts[0]
    print(f"\n{'robots':>6s} {'per robot steps/s':>17s} {'in all steps/s':>14s} "
          f"{'per robot / ' + str(base):>18s} {'in all / ' + str(base):>18s}")
    for n in counts:
        per, tot = runs[n]["per_robot"], runs[n]["total"]
        ratio = {"per_robot_over_base": paired(per, runs[base]["per_robot"]),
                 "total_over_base": paired(tot, runs[base]["total"])}
        out["robots"][n] = {"per_robot_steps_per_s": statistics.median(per), "total_steps_per_s": statistics.median(tot),
                            **{k: v["median"] for k, v in ratio.items()}, "ratio_ranges": ratio, "runs": runs[n]}
        print(f"{n:6d} {statistics.median(per):17.0f} {statistics.median(tot):14.0f} "
              f"{shown(ratio['per_robot_over_base']):>18s} {shown(ratio['total_over_base']):>18s}")
    if why is None:
        ratio = paired(link["two hosts"], link["one host"])
        out["hosts"]["lockstep"] = {"one_host_steps_per_s": statistics.median(link["one host"]),
                                    "two_hosts_steps_per_s": statistics.median(link["two hosts"]),
                                    "two_over_one": ratio["median"], "ratio_range": ratio, "runs": link}
        print(f"\none robot, lockstep: one host {statistics.median(link['one host']):.0f} steps/s, two hosts "
              f"{statistics.median(link['two hosts']):.0f} steps/s: {shown(ratio)}")
        if a.rate > 0:
            rt = {"dt": 1.0 / a.rate, "trial_period": a.seconds, "trials": 1, "metrics.sample_period": 10.0 / a.rate,
                  "initial.q": [1.3, 0.2], "initial.dq": [0.0, 0.0]}
            print(f"real time at {a.rate:g} Hz, {a.seconds:g} s: missed deadlines, state->command latency p50 / p99 (ms)")
            for label, on in (("one host", None), ("two hosts", "multicast")):
                end = one_robot(a.scenario, rt, on, mode="realtime")
                row = {k: end.get(k) for k in ("missed_fraction", "latency_ms_p50", "latency_ms_p99", "trial_steps")}
                out["hosts"].setdefault("realtime", {})[label] = row | {"rate_hz": a.rate, "link": end.get("link")}
                if None in row.values():
                    print(f"  {label:9s} no real-time figures from the plant: {row}", flush=True)
                    continue
                print(f"  {label:9s} {100 * row['missed_fraction']:6.2f} % {row['latency_ms_p50']:7.3f} "
                      f"{row['latency_ms_p99']:7.3f}", flush=True)
    else:
        out["hosts"] = {"unavailable": why}
    out["netem"] = hosts.netem_error() or "available"
    print(f"delay and loss on the link (netem): {out['netem']}")
    write_json(a.json, out)
    return 0


main = main_of(_main)


if __name__ == "__main__":
    raise SystemExit(main())
