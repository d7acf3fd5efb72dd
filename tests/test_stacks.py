"""A session's error about a process that is alive but silent (the lifecycle never answered: a hang
in DDS set-up before its first log line, seen once in CI) carries where that process is: its Python
stack, printed by the faulthandler every graph executable registers for SIGUSR1 before rclpy.init,
even while it is blocked in C. The process here is written in the test; it blocks in select(). And a
graph process whose exit hangs says where, and exits."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

from rehab_bringup.processes import Processes, handles_sigusr1

from helpers import wait_until

STUCK = """
import faulthandler, select, signal, sys
faulthandler.register(signal.SIGUSR1, all_threads=True)

def create_participant():
    select.select([], [], [], 600)          # blocked in C, as a participant's creation can be

create_participant()
"""


@pytest.mark.unit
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


HANGS_AT_EXIT = """
import sys, threading
from rclpy.node import Node
from rehab_runtime import runner
runner.EXIT_S = float(sys.argv[1])

class LeavesAThread(Node):
    done = True             # nothing to run: its process goes straight to its end

    def __init__(self, **kwargs):
        super().__init__("leaves_a_thread", **kwargs)
        threading.Thread(target=self.never_returns, name="never_returns").start()  # not a daemon: exit joins it

    def never_returns(self):
        threading.Event().wait()

sys.exit(runner.run([LeavesAThread]))
"""


@pytest.mark.system
def test_a_session_process_whose_exit_hangs_names_where_and_exits_1(tmp_path, ros_domain):
    """A graph process (a session's: REHAB_PARENT_PID set) whose nodes are torn down but whose interpreter
    cannot exit (a non-daemon thread that never returns: the exit joins it) does not outlive its session
    silently: past ``runner.EXIT_S`` it prints every thread's stack and exits 1. Without the bound it would
    wait forever (``communicate`` fails the test after 60 s)."""
    script = tmp_path / "hangs.py"
    script.write_text(HANGS_AT_EXIT)
    env = dict(os.environ, REHAB_PARENT_PID=str(os.getpid()))
    p = subprocess.Popen([sys.executable, str(script), "2.0"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        out, err = p.communicate(timeout=60)
    finally:
        p.kill()
    assert p.returncode == 1, (p.returncode, err[-2000:])
    assert "Timeout (0:00:02)!" in err and "never_returns" in err, err[-2000:]
