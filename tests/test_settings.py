"""The graph's settings (rehab_runtime.settings): the deployment's parameters, apart from the
experiment's schema the core holds, and docs/parameters.md's tables generated from both (no drift)."""
from __future__ import annotations

import re
import warnings
from pathlib import Path

import pytest
import yaml

from aan_core import params as P
from aan_core import scenario
from aan_core.laws import LAWS
from rehab_runtime import settings

pytestmark = pytest.mark.unit

ROOT = Path(__file__).resolve().parents[1]


def test_parameter_page_table_matches_the_schema():
    """The page's tables are the schemas': the experiment's, the table of every law the page has one
    for, the graph's settings, the recorder's and the live view's. A law added since the page was
    written (a module of aan_core/laws/) is named in a warning until the page is regenerated; a law the
    page documents that no longer exists fails."""
    page = (ROOT / "docs" / "parameters.md").read_text()
    tables = page[page.index("| parameter |"):]
    documented = re.findall(r"^Parameters of `controller.law: (\w+)`", tables, flags=re.M)
    assert set(documented) <= set(LAWS), f"docs/parameters.md documents laws there are not: " \
                                         f"{sorted(set(documented) - set(LAWS))}"
    undocumented = [name for name in LAWS if name not in documented]
    if undocumented:
        warnings.warn(f"docs/parameters.md has no table for the law(s) {', '.join(undocumented)}: regenerate its "
                      f"tables with: python -m rehab_runtime.settings")
    assert tables.strip() == settings.markdown_table(documented).strip(), (
        "regenerate docs/parameters.md's tables with: python -m rehab_runtime.settings")


def test_the_graphs_settings_extend_the_experiment_and_change_no_result():
    """Every core parameter is in the graph's schema, unchanged; the settings are none of the
    experiment's (not a change from the preset, not in the core's defaults)."""
    assert settings.SCHEMA.params[:len(P.PARAMS)] == P.PARAMS
    assert not {p.name for p in settings.RUNTIME} & set(P.BY_NAME)
    assert all(not p.scenario for p in settings.RUNTIME)
    sc = settings.load("paper-3.1a", {"graph.mode": "realtime"})
    assert sc["graph.mode"] == "realtime" and sc.changed_from_preset() == []
    assert sc.replace(trials=1)["graph.mode"] == "realtime"           # a copy keeps the schema it was made with
    with pytest.raises(scenario.ScenarioError, match="parameter 'graph.command_timeout' is now 'watchdog.command_timeout'"):
        settings.load("paper-3.1a", {"graph.command_timeout": 1.0})


def test_recorder_parameters_are_a_table_apart_from_the_scenario():
    names = [p.name for p in settings.RECORDER_PARAMS]
    assert names == ["output", "compression", "chunk_size", "max_chunk_interval", "discovery_period",
                     "all_namespaces", "scenario_name", "robots_file", "source_timestamps"]
    assert not set(names) & set(settings.BY_NAME)
    for p in settings.RECORDER_PARAMS:
        assert p.nodes == (settings.RECORDER,) and not p.scenario
        assert p.validate(p.default) == p.default
    spec = {p.name: p for p in settings.RECORDER_PARAMS}
    assert spec["chunk_size"].default == 786432 and spec["chunk_size"].range_text() == "[1024, 1073741824]"
    assert spec["compression"].choices == ("none", "zstd", "lz4")
    with pytest.raises(ValueError, match="compression"):
        spec["compression"].validate("gzip")
    scenario_table, rest = settings.markdown_table().split("\n\nRecorder (bag_recorder) parameters:\n\n")
    recorder_table, view_table = rest.split("\n\nLive view (live_view) parameters:\n\n")
    assert "`robot.m1`" in scenario_table and "`output`" not in scenario_table
    assert "`graph.mode`" in scenario_table.split("Graph settings")[1] and "`graph.mode`" not in P.markdown_table()
    assert recorder_table.count("\n") == len(names) + 1 and "`source_timestamps` | bool | `false`" in recorder_table
    assert view_table.count("\n") == len(settings.VIEW_PARAMS) + 1 and "`max_rate` | double | `100.0` | Hz" in view_table
    assert all(p.nodes == (settings.VIEW,) and not p.scenario for p in settings.VIEW_PARAMS)


@pytest.mark.parametrize("old", sorted(settings.RENAMED))
def test_a_renamed_parameter_is_refused_naming_its_new_name(old):
    """The watchdogs are one group now (watchdog.*): an old name, in a scenario or a parameter file, is
    refused in one line naming the new one, never ignored; the new name takes the value."""
    new = settings.RENAMED[old]
    assert new in settings.BY_NAME and old not in settings.BY_NAME
    said = f"parameter {old!r} is now {new!r}"
    with pytest.raises(scenario.ScenarioError, match=re.escape(said)):
        settings.build("x", {old: 0.5})
    group, _, leaf = old.partition(".")
    with pytest.raises(scenario.ScenarioError, match=re.escape(said)):
        scenario.parse_param_file(yaml.safe_dump({"/**": {"ros__parameters": {group: {leaf: 0.5}}}}),
                                  schema=settings.SCHEMA)
    assert settings.build("x", {new: 0.5}).values[new] == 0.5


def test_a_pickled_graph_scenario_keeps_the_graphs_schema():
    import pickle
    sc = settings.load("paper-3.1a", {"graph.mode": "realtime"})
    back = pickle.loads(pickle.dumps(sc))
    assert back == sc and back.schema is settings.SCHEMA and back.replace(trials=1)["graph.mode"] == "realtime"
