"""``./rehab perf view``: what the live view costs the graph. Lockstep, the two-process layout, one
session each way, interleaved in every round: no view; the view and no viewer; the view with one
viewer that reads everything it subscribed to (every topic); the view with one viewer that subscribes
to every topic and never reads (beside "no viewer": what a viewer that does not read costs). Steps per second of the graph, and the ratios to no view within each round (median and
range over rounds), because these machines are shared and noisy.
"""
from __future__ import annotations

import argparse
import json
import re
import socket
import statistics
import threading
import time

from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from rehab_bringup import session

from .graph_rates import main_of, paired, shown, write_json

PROTOCOL = "foxglove.sdk.v1"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def viewer(port: int, reads: bool, stop: threading.Event, counts: dict) -> None:
    """A Foxglove client: connects as soon as the server listens, subscribes to every channel
    advertised, then reads all (``reads``) or, once /joint_states and /stiffness have come (its
    subscriptions hold), nothing. ``counts``: messages read, subscriptions the server refused."""
    while not stop.is_set():
        try:
            ws = connect(f"ws://127.0.0.1:{port}", subprotocols=[PROTOCOL], open_timeout=2, max_size=None)
            break
        except OSError:
            time.sleep(0.05)        # the server is not listening yet
    else:
        return
    with ws:
        ids, topic, refused, delivered = {}, {}, [], set()    # channel → subscription id → topic
        while not stop.is_set():
            try:
                m = ws.recv(timeout=0.2)
            except TimeoutError:
                m = None
            except ConnectionClosed:
                break
            # foxglove-sdk advertises a channel before it registers it for the client: a subscription
            # it refused ("Unknown channel ID") is sent again on the next message read, not at once
            if refused:
                ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": ids[c], "channelId": c}
                                                                         for c in refused]}))
                refused.clear()
            if isinstance(m, str):
                op = json.loads(m)
                if op.get("op") == "advertise":
                    fresh = {ch["id"]: len(ids) + k + 1 for k, ch in enumerate(op["channels"])}
                    ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": s, "channelId": c}
                                                                             for c, s in fresh.items()]}))
                    ids |= fresh
                    topic |= {fresh[ch["id"]]: ch["topic"] for ch in op["channels"]}
                elif op.get("op") == "status" and (r := re.fullmatch(r"Unknown channel ID: (\d+)",
                                                                      op.get("message", ""))):
                    refused.append(int(r[1]))
                    counts["refused"] = counts.get("refused", 0) + 1
            elif m is not None:
                counts["messages"] = counts.get("messages", 0) + 1
                if m[0] == 0x01:        # message data: its subscription id first
                    delivered.add(topic.get(int.from_bytes(m[1:5], "little")))
                if not reads and {"/joint_states", "/stiffness"} <= delivered:
                    stop.wait()     # its subscriptions to the graph's fast topics hold: never reads again
                    break


def run(scenario: str, over: dict, how: str) -> dict:
    port = free_port() if how != "off" else None
    stop, counts = threading.Event(), {}
    t = None
    if port and how != "no viewer":
        t = threading.Thread(target=viewer, args=(port, how == "reading", stop, counts), daemon=True)
        t.start()
    try:
        res = session.run_session(scenario, layout="sides", overrides=over, quiet=True, timeout=600, view=port)
    finally:
        stop.set()
        if t:
            t.join(timeout=10)
    end = res["session_end"] | res["nodes"]["/robot_sim"]
    return {"steps_per_s": end["steps"] / end["run_wall_s"], "viewer_messages": counts.get("messages", 0),
            "viewer_refused": counts.get("refused", 0)}


def _main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="rehab perf view", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="paper-3.3")
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds per run (dt = 1 ms)")
    ap.add_argument("--repeat", type=int, default=3, help="rounds (at least 1)")
    ap.add_argument("--json", metavar="OUT")
    a = ap.parse_args(argv)
    if a.repeat < 1 or a.seconds <= 0:
        ap.error("--repeat is at least 1 and --seconds more than 0")
    session.stop_on_signals()
    over = {"dt": 1e-3, "trial_period": a.seconds / 2, "trials": 2, "metrics.sample_period": 0.01}
    ways = ("off", "no viewer", "reading", "never reading")
    runs = {w: [] for w in ways}
    got = {w: [] for w in ways}
    refused = {w: 0 for w in ways}
    print(f"bench view: {a.scenario}, lockstep, two-process layout, {a.seconds:g} s simulated per run, "
          f"{a.repeat} rounds (interleaved)", flush=True)
    for r in range(a.repeat):
        for w in ways:
            x = run(a.scenario, over, w)
            runs[w].append(x["steps_per_s"])
            got[w].append(x["viewer_messages"])
            refused[w] += x["viewer_refused"]
        print(f"  round {r + 1}: " + "  ".join(f"{w} {runs[w][-1]:6.0f}" for w in ways) + " steps/s; the reading "
              f"viewer got {got['reading'][-1]} messages", flush=True)
    if any(refused.values()):
        print("note: the server refused subscriptions it had just advertised (foxglove-sdk), sent again: "
              + ", ".join(f"{w} {n}" for w, n in refused.items() if n), flush=True)
    out = {"scenario": a.scenario, "seconds": a.seconds, "repeat": a.repeat, "ways": {}}
    print(f"\n{'view':14s} {'steps/s':>8s} {'/ no view':>18s} {'/ view, no viewer':>18s}")
    for w in ways:
        ratio, alone = paired(runs[w], runs["off"]), paired(runs[w], runs["no viewer"])
        out["ways"][w] = {"steps_per_s": statistics.median(runs[w]), "over_off": ratio["median"], "ratio_range": ratio,
                          "over_no_viewer": alone["median"], "over_no_viewer_range": alone, "runs": runs[w],
                          "viewer_messages": got[w], "viewer_refused": refused[w]}
        print(f"{w:14s} {statistics.median(runs[w]):8.0f} {shown(ratio):>18s} {shown(alone):>18s}")
    write_json(a.json, out)
    return 0


main = main_of(_main)


if __name__ == "__main__":
    raise SystemExit(main())
