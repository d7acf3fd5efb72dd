"""Test tiers (pytest.ini): every test is exactly one of ``unit``, ``ros`` or ``system``, so that
``./rehab test -m unit`` (or ``-m "unit or ros"``) selects what it says. The core's tests
(src/aan_core/test) are ``unit``; the modules under tests/ mark themselves. A ``unit`` test that
starts DDS fails, naming its tier."""
from __future__ import annotations

import os
import re
from pathlib import Path

import pytest

try:                        # the core's tests also run where rclpy is not installed
    import rclpy.context
except ImportError:         # pragma: no cover - depends on the environment
    rclpy = None

TIERS = ("unit", "ros", "system")
#: beside its tier, a test may be ``alone``: its verdict is the machine's, not only the product's (its timing:
#: a graph on the wall clock, the real-time guard, a bound in seconds; or state every process shares, the
#: files in /dev/shm). ./rehab test runs them after the rest, one at a time; with workers and
#: ``--dist loadgroup`` they are one xdist group (one worker, one after the other)
MARKS = TIERS + ("alone",)
CORE_TESTS = Path(__file__).parent / "src" / "aan_core" / "test"


def pytest_configure(config):
    """``-m`` selects tiers: a word that names none is a mistake (pytest would just deselect all)."""
    words = set(re.findall(r"[A-Za-z_]\w*", config.option.markexpr or "")) - {"and", "or", "not"}
    unknown = sorted(words - set(MARKS))
    if unknown:
        raise pytest.UsageError(f"-m {config.option.markexpr!r}: {', '.join(map(repr, unknown))} is not a tier; "
                                f"the tiers are {', '.join(TIERS)} (and a test may be alone)")


@pytest.hookimpl(tryfirst=True)         # before -m deselects by these markers
def pytest_collection_modifyitems(config, items):
    wrong = []
    for item in items:
        tiers = {m.name for m in item.iter_markers() if m.name in TIERS}
        if not tiers and CORE_TESTS in Path(str(item.path)).parents:
            item.add_marker(pytest.mark.unit)
            tiers = {"unit"}
        if len(tiers) != 1:
            wrong.append(f"{item.nodeid}: {sorted(tiers) or 'none'}")
        if item.get_closest_marker("alone") is not None:
            if "unit" in tiers:
                wrong.append(f"{item.nodeid}: a unit test is never alone (no DDS, no clock: CPU only)")
            item.add_marker(pytest.mark.xdist_group("alone"))
    if wrong:
        raise pytest.UsageError("every test needs exactly one tier marker (" + ", ".join(TIERS) + "), and no unit test is alone:\n  "
                                + "\n  ".join(wrong))


@pytest.fixture(autouse=True)
def _unit_tests_start_no_dds(request, monkeypatch):
    if rclpy is not None and request.node.get_closest_marker("unit") is not None:
        def refuse(self, *args, **kwargs):
            raise RuntimeError(f"{request.node.nodeid} is marked 'unit' but starts DDS (rclpy.init): "
                               "mark it 'ros' or 'system'")
        monkeypatch.setattr(rclpy.context.Context, "init", refuse)


@pytest.fixture
def rerun(request):
    """``rerun(why)``: a test says it runs its case again (a precondition the machine broke, e.g. a stall
    before the fault it injects), and why; every rerun is counted and named at the end of the run. Kept
    in the test's report (``user_properties``), so that it reaches the end of a run whose tests ran in
    worker processes (pytest-xdist) too."""
    def note(why: str) -> None:
        request.node.user_properties.append(("rerun", why))
    return note


def pytest_terminal_summary(terminalreporter):
    """The reruns, last but for pytest's own closing line: a test that passed on a second try says so."""
    noted: dict = {}        # test → its reruns, from its latest report (each phase's holds those before)
    for reports in terminalreporter.stats.values():
        for rep in reports:
            said = [why for name, why in getattr(rep, "user_properties", ()) if name == "rerun"]
            if said and len(said) > len(noted.get(rep.nodeid, ())):
                noted[rep.nodeid] = said
    reruns = [(nodeid, why) for nodeid, said in noted.items() for why in said]
    if not reruns:
        return
    terminalreporter.section("reruns")
    for nodeid, why in reruns:
        terminalreporter.write_line(f"rerun: {nodeid}: {why}")
    terminalreporter.write_line(f"{len(reruns)} rerun(s) in {len(noted)} test(s)")
    # ./rehab test's runs: said again after the last of them (by pytest-xdist's controller, not its workers)
    if os.environ.get("REHAB_RERUNS") and not hasattr(terminalreporter.config, "workerinput"):
        with open(os.environ["REHAB_RERUNS"], "a") as f:
            f.writelines(f"rerun: {nodeid}: {why}\n" for nodeid, why in reruns)
