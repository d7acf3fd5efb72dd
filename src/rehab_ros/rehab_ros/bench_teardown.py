"""./rehab bench teardown: how often a process hangs destroying its DDS participant when the
processes of a domain exit together, with plain ``destroy_node`` and with :func:`runner.teardown`.

Each round starts ``--processes`` processes in a fresh domain, each a node with 20 publishers and
20 subscriptions, which all destroy themselves within the same 80 ms (the end of a session); a
process not gone ``--hang-after`` seconds later is counted as hung (and killed). The workaround in
runner.participant_teardown_turn exists for the plain case; rerun this when the Fast DDS wheels
change to see whether it is still needed.
"""
from __future__ import annotations

import argparse
import json
import os
import random
import subprocess
import sys
import time

ENDPOINTS = 20


def child(at: float, mode: str, k: int) -> int:
    import rclpy
    from rclpy.node import Node
    from std_msgs.msg import Empty
    from rehab_ros import runner
    rclpy.init()
    node = Node(f"teardown_{k}")
    keep = ([node.create_publisher(Empty, f"t{i}", 10) for i in range(ENDPOINTS)]
            + [node.create_subscription(Empty, f"t{i}", lambda m: None, 10) for i in range(ENDPOINTS)])
    while time.time() < at:          # a shared wall-clock instant across processes (not control logic)
        time.sleep(0.001)
    if mode == "plain":
        node.destroy_node()
    else:
        runner.teardown(None, [node])
    del keep
    rclpy.try_shutdown()
    return 0


def one_round(mode: str, processes: int, hang_after: float) -> float | None:
    """Seconds from the first scheduled exit until every process is gone, or None if one hung."""
    from rehab_ros import session
    dom = session.allocate_domain()
    env = session.session_env(dom)
    at = time.time() + 2.0 + 0.2 * processes      # after every process has discovered the others
    procs = [subprocess.Popen([sys.executable, "-m", "rehab_ros.bench_teardown", "--child",
                               str(at + random.uniform(0.0, 0.08)), mode, str(k)], env=env,
                              stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                              pass_fds=(session.domain_lock_fd(dom),))
             for k in range(processes)]
    try:
        give_up = at + 0.08 + hang_after
        for p in procs:
            try:
                p.wait(max(0.0, give_up - time.time()))
            except subprocess.TimeoutExpired:
                pass
        done = time.time()
        return None if any(p.poll() is None for p in procs) else done - at
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
            p.wait()
        session.release_domain(dom)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv[:1] == ["--child"]:
        return child(float(argv[1]), argv[2], int(argv[3]))
    ap = argparse.ArgumentParser(prog="rehab bench teardown", description=__doc__.split("\n\n")[0])
    ap.add_argument("--rounds", type=int, default=30)
    ap.add_argument("--processes", type=int, default=6)
    ap.add_argument("--hang-after", type=float, default=15.0, metavar="S")
    ap.add_argument("--modes", default="plain,turn", help="plain: destroy_node; turn: runner.teardown")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    modes = [m.strip() for m in a.modes.split(",") if m.strip()]
    runs: dict = {m: [] for m in modes}
    for r in range(a.rounds):             # modes interleaved: both see the same machine load
        for mode in modes:
            runs[mode].append(one_round(mode, a.processes, a.hang_after))
        print(f"  round {r + 1}/{a.rounds}: " + "  ".join(
            f"{m} {'HUNG' if runs[m][-1] is None else format(runs[m][-1], '.2f') + ' s'}" for m in modes), flush=True)
    out = {"processes": a.processes, "endpoints_per_process": 2 * ENDPOINTS, "modes": {}}
    print()
    for mode, secs in runs.items():
        ok = sorted(x for x in secs if x is not None)
        med = ok[len(ok) // 2] if ok else None
        out["modes"][mode] = {"rounds": len(secs), "hung": len(secs) - len(ok), "median_exit_s": med}
        print(f"{mode:5s}: {len(secs) - len(ok)}/{len(secs)} rounds with a hung process; median time until all "
              f"exited {'-' if med is None else format(med, '.2f') + ' s'}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
