"""A test that runs its case again says so (the ``rerun`` fixture of the root conftest): every rerun is
named, with its reason, in the run's last lines and counted; a run without one prints nothing of it."""
from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = pytest.mark.unit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _inner(tmp_path, body: str, *extra: str, reruns: str | None = None):
    (tmp_path / "test_probe.py").write_text("import pytest\npytestmark = pytest.mark.unit\n" + body)
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("REHAB_RERUNS", None)           # the probes' reruns never join the outer ./rehab test's list
    if reruns is not None:
        env["REHAB_RERUNS"] = reruns
    return subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-p", "conftest",
                           "-c", os.devnull, "--rootdir", str(tmp_path), "-W", "ignore::pytest.PytestUnknownMarkWarning",
                           *extra, str(tmp_path / "test_probe.py")],
                          capture_output=True, text=True, env=env, timeout=120)


@pytest.mark.parametrize("workers", [(), ("-n", "2")], ids=["in-process", "xdist"])
def test_reruns_are_named_and_counted_in_the_last_lines(tmp_path, workers):
    """In one process, and with the tests in pytest-xdist's workers (as ./rehab test -m unit runs them)."""
    r = _inner(tmp_path, "def test_a(rerun):\n    rerun('the machine stalled')\n    rerun('again')\n"
                         "def test_b(rerun):\n    rerun('late departure')\n", *workers)
    lines = r.stdout.strip().splitlines()
    assert r.returncode == 0, r.stdout + r.stderr
    assert "rerun: test_probe.py::test_a: the machine stalled" in lines and "rerun: test_probe.py::test_b: late departure" in lines
    assert lines[-2] == "3 rerun(s) in 2 test(s)" and lines[-1].startswith("2 passed"), lines[-4:]


def test_a_run_without_reruns_says_nothing_of_them(tmp_path):
    r = _inner(tmp_path, "def test_a(rerun):\n    pass\n")
    assert r.returncode == 0 and "rerun:" not in r.stdout and "rerun(s)" not in r.stdout, r.stdout


def test_under_rehab_test_each_runs_reruns_are_kept_for_its_last_lines(tmp_path):
    """``./rehab test`` runs the tiers as three pytest runs and says every run's reruns again at the end:
    each run appends its lines to the file ``REHAB_RERUNS`` names."""
    kept = tmp_path / "reruns"
    kept.write_text("rerun: an_earlier_run.py::test_x: a stall\n")
    r = _inner(tmp_path, "def test_a(rerun):\n    rerun('the machine stalled')\n", "-n", "2", reruns=str(kept))
    assert r.returncode == 0, r.stdout + r.stderr
    assert kept.read_text().splitlines() == ["rerun: an_earlier_run.py::test_x: a stall",
                                             "rerun: test_probe.py::test_a: the machine stalled"]
