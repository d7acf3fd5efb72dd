"""A session's error about a process that is alive but silent (the lifecycle never answered: a hang
in DDS set-up before its first log line, seen once in CI) carries where that process is: its Python
stack, printed by the faulthandler every graph executable registers for SIGUSR1 before rclpy.init,
even while it is blocked in C. The process here is written in the test; it blocks in select()."""
from __future__ import annotations

import os
import sys

import pytest

from rehab_bringup.processes import Processes, handles_sigusr1

from helpers import wait_until

pytestmark = pytest.mark.unit

STUCK = """
import faulthandler, select, signal, sys
faulthandler.register(signal.SIGUSR1, all_threads=True)

def create_participant():
    select.select([], [], [], 600)          # blocked in C, as a participant's creation can be

create_participant()
"""


def test_the_stacks_of_a_silent_process_name_where_it_is_blocked(tmp_path):
    script = tmp_path / "stuck.py"
    script.write_text(STUCK)
    procs = Processes(tmp_path, dict(os.environ))
    try:
        p = procs.start("aan_controller", "force_observer", [], "force_observer0", prefix=(sys.executable, str(script)))
        wait_until(lambda: handles_sigusr1(p.pid), 20.0, what="the stuck process's SIGUSR1 handler")
        text = procs.stacks()
        assert f"--- force_observer0 (pid {p.pid}):" in text, text
        assert "create_participant" in text and "stuck.py" in text, text
        assert p.poll() is None                  # asked, not killed
    finally:
        procs.close()
