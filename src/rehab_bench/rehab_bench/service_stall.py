"""``./rehab perf stall``: does a new service client stall the control loop? The state → command latency
of a real-time session (the plant's p50/p99, its missed deadlines) side by side in one run: with no
client, with new clients asking the controller's own process (its parameter service, as a trial
service in the controller would be asked), and with new clients asking the trial action's process
(``aan_controller trial_action``, where the trial action and its services live). The trial action's
process runs in all three cases, so that they differ only in whom the clients ask.

A service's first answer to a new client holds its process while the RMW matches the client's reader
(docs/realtime.md); the trial action is in a process of its own so that this is never the control
loop's. A client here is made, asks once, and is destroyed, ``--rate`` times a second.

    ./rehab perf stall [--seconds S] [--rate HZ] [--dt DT] [--json OUT]
"""
from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys

from rehab_bringup import session
from rehab_bringup.errors import VerdictError
from rehab_bringup.processes import executable
from rehab_runtime import domains

#: a process making a new parameter client of ``target`` every 1/rate s and asking it once
PEST = """
import signal, sys, time
import rclpy
from rcl_interfaces.srv import GetParameters
from rclpy.signals import SignalHandlerOptions
target, rate = sys.argv[1], float(sys.argv[2])
stop = []
signal.signal(signal.SIGTERM, lambda *a: stop.append(1))
rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
node = rclpy.create_node("new_clients")
asked = answered = 0
while not stop:
    cli = node.create_client(GetParameters, target + "/get_parameters")
    t = time.monotonic()
    if cli.wait_for_service(timeout_sec=1.0):
        fut = cli.call_async(GetParameters.Request(names=["use_sim_time"]))
        rclpy.spin_until_future_complete(node, fut, timeout_sec=1.0)
        asked += 1
        answered += fut.done()
    node.destroy_client(cli)
    time.sleep(max(0.0, 1.0 / rate - (time.monotonic() - t)))
print(f"{asked} {answered}", flush=True)
"""

CASES = ("none", "controller", "trial_action")


def _one(case: str, over: dict, rate: float) -> dict:
    dom = domains.allocate_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    side = []
    try:
        # the trial action's process in every case: the cases differ only in whom the new clients ask
        side.append(subprocess.Popen([executable("aan_controller", "trial_action")], env=env,
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        if case != "none":
            target = "/aan_controller" if case == "controller" else "/trial_action"
            side.append(subprocess.Popen([sys.executable, "-c", PEST, target, str(rate)], env=env,
                                         stdout=subprocess.PIPE, text=True))
        try:
            res = session.run_session("paper-3.1a", mode="realtime", overrides=over, domain_id=dom, quiet=True,
                                      timeout=300)
        except VerdictError as e:          # a benchmark reports a failed verdict's figures too
            res = e.result
        asked = answered = 0
        for p in side:
            p.send_signal(signal.SIGTERM)
            out = p.communicate(timeout=30)[0]
            if out:
                asked, answered = (int(x) for x in out.split())
        plant = res["nodes"]["/robot_sim"]
        return {"case": case, "latency_ms_p50": plant.get("latency_ms_p50"), "latency_ms_p99": plant.get("latency_ms_p99"),
                "missed_fraction": plant.get("missed_fraction"), "clients_asked": asked, "clients_answered": answered}
    finally:
        for p in side:
            if p.poll() is None:
                p.kill()
        domains.release_domain(dom)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab perf stall", description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="the trial's T, s (two trials per case)")
    ap.add_argument("--rate", type=float, default=5.0, help="new clients per second")
    ap.add_argument("--dt", type=float, default=0.002, help="the robot's period, s")
    ap.add_argument("--json", default=None, help="the figures as JSON")
    a = ap.parse_args(argv)
    # a gentle start (near the goal, at rest): the figures are the loop's timing (as perf graph)
    over = {"dt": a.dt, "trial_period": a.seconds, "trials": 2, "metrics.sample_period": 10 * a.dt,
            "initial.q": [1.3, 0.2], "initial.dq": [0.0, 0.0]}
    rows = [_one(case, over, a.rate) for case in CASES]
    print(f"state -> command latency, real time at {1 / a.dt:g} Hz, {a.rate:g} new service clients/s "
          f"(made, asked once, destroyed), two trials of {a.seconds:g} s each, one run:")
    print(f"{'clients ask':<14}{'p50 ms':>9}{'p99 ms':>9}{'missed':>9}{'asked':>7}{'answered':>10}")
    for r in rows:
        fmt = lambda v, f: "-" if v is None else format(v, f)      # noqa: E731
        print(f"{r['case']:<14}{fmt(r['latency_ms_p50'], '9.3f')}{fmt(r['latency_ms_p99'], '9.3f')}"
              f"{fmt(r['missed_fraction'], '9.4f')}{r['clients_asked']:>7}{r['clients_answered']:>10}")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": rows, "dt": a.dt, "rate": a.rate, "seconds": a.seconds}, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
