"""Cohorts and the benchmark's tool, in this process (Dask and the graph: tests/test_benchmark.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from aan_core import benchmark, offline, scenario
from aan_core.batch import simulate_batch
from aan_core.cohort import load_cohort


@pytest.fixture(scope="module")
def stroke():
    return load_cohort("stroke")


def test_a_patient_is_reproducible_from_cohort_seed_and_index_alone(stroke):
    again = load_cohort("stroke")
    forward = [stroke.draw(5, i) for i in range(30)]
    backward = [again.draw(5, i) for i in reversed(range(30))][::-1]
    assert forward == backward
    assert stroke.draw(6, 3) != stroke.draw(5, 3)
    cls, sc = stroke.patient(5, 3)
    assert sc.values == again.patient(5, 3)[1].values and cls == forward[3][0]


def test_classes_follow_their_shares_and_values_their_ranges(stroke):
    draws = [stroke.draw(1, i) for i in range(1500)]
    for name, (share, specs) in stroke.classes.items():
        mine = [v for c, v in draws if c == name]
        assert len(mine) / len(draws) == pytest.approx(share, abs=0.04)
        for key, spec in specs.items():
            if isinstance(spec, dict) and "uniform" in spec:
                lo, hi = spec["uniform"]
                xs = np.asarray([v[key] for v in mine], dtype=float)
                assert xs.min() >= lo and xs.max() <= hi and xs.max() - xs.min() > 0.5 * (hi - lo)
    assert len({v["patient.tremor.seed"] for _, v in draws}) > 1400


def test_a_batch_of_cohort_patients_equals_each_patient_run_alone(stroke):
    over = dict(benchmark.CONTROLLERS["error-based"], trials=2)
    scs = [stroke.patient(2, i, over)[1] for i in range(3)]
    for sc, got in zip(scs, simulate_batch(scs)):
        want = offline.simulate(sc)
        for a, b in zip(want.trials, got.trials):
            for k, v in a.to_json().items():
                w = b.to_json()[k]
                if isinstance(v, list) or isinstance(v, float):
                    np.testing.assert_allclose(np.asarray(w, float), np.asarray(v, float), rtol=0, atol=1e-12,
                                               err_msg=k)
                else:
                    assert v == w, k


def test_a_chunk_gives_its_patients_what_any_other_chunking_gives(stroke):
    whole = benchmark.run_chunk(stroke, 4, "minimal", 0, 5, 2)
    part = benchmark.run_chunk(stroke, 4, "minimal", 3, 5, 2)
    assert part["classes"] == whole["classes"][3:]
    for k in benchmark.METRICS:
        np.testing.assert_allclose(part[k], whole[k][3:], rtol=0, atol=1e-12, err_msg=k)


@pytest.mark.parametrize("text, why", [
    ("cohort: {classes: {a: {parameters: {patient.nope: 1.0}}}}", "unknown parameter 'patient.nope'"),
    ("cohort: {classes: {a: {parameters: {controller.law: fixed}}}}", "structural"),
    ("cohort: {classes: {a: {parameters: {patient.voluntary.strength: {beta: [1, 2]}}}}}", "a distribution is one of"),
    ("cohort: {classes: {a: {parameters: {patient.voluntary.strength: {uniform: [0.5, 3.0]}}}}}", "out of range"),
    ("cohort: {classes: {a: {share: -1}}}", "share must be a number > 0"),
    ("cohort: {classes: {}}", "at least one class"),
    ("cohort: {scenario: benchmark-reach, extra: 1, classes: {a: {}}}", "unknown cohort key"),
    ("classes: {a: {}}", "one top-level key 'cohort'"),
])
def test_a_bad_cohort_is_refused_in_one_line_naming_the_cause(tmp_path, text, why):
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(scenario.ScenarioError, match=why) as e:
        load_cohort(str(path))
    assert "\n" not in str(e.value)


def test_the_command_prints_a_table_writes_json_figures_and_an_exported_patient(tmp_path, capsys):
    out, plots = tmp_path / "b.json", tmp_path / "plots"
    rc = benchmark.main(["stroke", "--patients", "4", "--trials", "2", "--scheduler", "none", "--chunk", "2",
                         "--controllers", "fixed,error-based", "--json", str(out), "--plot", str(plots)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS error (rad)" in text and "error-based" in text and "class " in text
    doc = json.loads(out.read_text())
    assert doc["patients"] == 4 and doc["trials"] == 2 and set(doc["controllers"]) == {"fixed", "error-based"}
    assert len(doc["patients_metrics"]["fixed"]["rms_error"]) == 4
    assert {p.name for p in plots.iterdir()} == {"learning_curves.png", "classes.png", "participation_error.png"}
    # the table's mean is the mean over patients of each patient's mean over the trials
    per = np.mean(np.asarray(doc["patients_metrics"]["fixed"]["rms_error"]), axis=1)
    assert doc["controllers"]["fixed"]["table"]["rms_error"]["mean"] == pytest.approx(per.mean(), rel=1e-12)
    exported = tmp_path / "p.yaml"
    assert benchmark.main(["stroke", "--export", "2", "--controllers", "fixed", "--out", str(exported),
                           "--trials", "2"]) == 0
    _, want = load_cohort("stroke").patient(0, 2, dict(benchmark.CONTROLLERS["fixed"], trials=2))
    assert scenario.load(str(exported)).values == want.values


@pytest.mark.parametrize("argv, why", [
    (["stroke", "--controllers", "nope"], "unknown controller(s) nope"),
    (["no-such-cohort"], "no cohort named 'no-such-cohort'"),
    (["stroke", "--export", "1"], "--export INDEX needs --out FILE"),
])
def test_bad_arguments_get_one_line_and_exit_2(capsys, argv, why):
    assert benchmark.main(argv) == 2
    err = capsys.readouterr().err
    assert why in err and err.count("\n") == 1 and "Traceback" not in err
