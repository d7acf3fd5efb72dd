"""``./rehab demo``: paper-3.1a through the multi-process node graph, recorded to bags/, summary printed."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from . import session


def main(argv=None) -> int:
    bag = None
    if session.recorder_available():
        bag = str(Path("bags") / f"paper-3.1a-{time.strftime('%Y%m%d-%H%M%S')}.mcap")
    print("running paper-3.1a (Sect. 3.1, w = 0.4, 4 trials of 10 s, dt = 1 ms) through the node graph: "
          "robot_sim, force_observer, aan_controller, patient_emulator, one process each", flush=True)
    args = ["paper-3.1a", "--json", "bags/paper-3.1a-summary.json"] + (["--bag", bag] if bag else ["--no-bag"])
    code = session.main(args)
    if code == 0 and bag:
        try:
            from . import bagtool
            bagtool.main(["info", bag])
        except Exception as e:  # the recording is evidence: say plainly if it cannot be read
            print(f"error: cannot read {bag}: {e}", file=sys.stderr)
            return 1
    return code


if __name__ == "__main__":
    raise SystemExit(main())
