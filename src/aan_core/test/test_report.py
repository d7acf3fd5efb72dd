"""The run table (aan_core.report.table) says when a session departed from its scenario while it ran: a
therapist's between-trial parameters, a trial that ran other than T; the paper's numbers are then shown
only for the trials before (a run that departed is not the paper's experiment)."""
from __future__ import annotations

import pytest

from aan_core import offline, report, scenario

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def run():
    return offline.simulate(scenario.load("paper-3.1a")).to_json()          # the preset as it is


def _paper_cells(text: str, index: int) -> str:
    row = next(ln for ln in text.splitlines() if ln.split("|")[0].split()[:1] == [str(index)])
    return row.split("|")[1]


def test_the_preset_as_it_ran_is_compared_with_the_paper_in_every_trial(run):
    text = report.table(run)
    assert "changed between trials" not in text and "reproduced by our reading" in text
    assert all("%" in _paper_cells(text, t["index"]) for t in run["trials"])


def test_a_change_between_trials_keeps_the_paper_to_the_trials_before_it(run):
    text = report.table(run | {"changed_between_trials": {"3": {"controller.gamma": 0.5}}})
    assert ("changed between trials: from trial 3: controller.gamma = 0.5 (the paper's numbers, for the preset, "
            "are shown up to trial 2)") in text, text
    assert "%" in _paper_cells(text, 1) and "%" in _paper_cells(text, 2)
    assert "%" not in _paper_cells(text, 3) and "%" not in _paper_cells(text, 4)
    assert "reproduced by our reading" not in text and "paper [" not in text


def test_a_trial_that_ran_other_than_t_is_named(run):
    text = report.table(run | {"trial_periods_s": {"1": 0.5}})
    assert ("trials that ran other than T: trial 1: 0.5 s (the paper's numbers, for the preset, are not shown)"
            in text), text
    assert not any("%" in _paper_cells(text, t["index"]) for t in run["trials"])
