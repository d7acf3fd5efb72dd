"""Cohorts and the benchmark's tool, in this process (Dask and the graph: tests/test_benchmark.py)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from aan_core import benchmark, cohort, offline, scenario, stats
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
                given = [v for v in mine if key in v]
                share = spec.get("fraction", 1.0)                # the others keep the task's value
                n = len(mine)
                assert abs(len(given) / n - share) <= 4 * (share * (1 - share) / n) ** 0.5 + 1e-12, key
                if share < 0.1:
                    continue
                xs = np.asarray([v[key] for v in given], dtype=float)
                assert xs.min() >= lo and xs.max() <= hi and xs.max() - xs.min() > 0.5 * (hi - lo)
    assert len({v["patient.tremor.seed"] for _, v in draws}) > 1400


def test_what_the_docs_say_of_the_cohort_holds_for_the_patients_drawn(stroke):
    """docs/benchmark.md and the cohort file, read against 2,000 patients drawn (the values each patient
    runs with, not the file's ranges): error-based's f_R (from the shipped controllers file) is below the
    retention of every mild and moderate patient and above it for the two thirds of severe patients who
    draw less, 13 % of the cohort (0.2 x 2/3 of U(0.70, 0.85)); from mild to severe the patients are
    weaker (strength and maximum torque), shorter in range, more spastic and tire faster (class medians);
    tremor is drawn by a share of the moderate and severe classes only, larger in the severe, none in
    the mild; every patient learns and forgets (one_state, retention < 1), and answers its stretch with a
    reflex delay of 25-50 ms."""
    f_R = benchmark.CONTROLLERS["error-based"]["error_based.forgetting"]
    patients = [stroke.patient(11, i) for i in range(2000)]
    by = {c: [sc.values for k, sc in patients if k == c] for c in ("mild", "moderate", "severe")}
    first = lambda v, key: float(np.ravel(v[key])[0])           # noqa: E731 (per-joint values: one draw)
    for c in ("mild", "moderate"):
        assert min(first(v, "patient.adaptation.retention") for v in by[c]) >= f_R, c
    under = [k for k, sc in patients if first(sc.values, "patient.adaptation.retention") < f_R]
    assert set(under) == {"severe"}
    n, p = len(patients), 0.2 * (0.8 - 0.7) / (0.85 - 0.7)
    assert abs(len(under) / n - p) < 4 * (p * (1 - p) / n) ** 0.5, len(under) / n
    median = lambda c, key: float(np.median([first(v, key) for v in by[c]]))     # noqa: E731
    for key, rising in (("patient.voluntary.strength", False), ("patient.max_torque", False),
                        ("patient.voluntary.rom", False), ("patient.spasticity.gain", True),
                        ("patient.fatigue.rate", True)):
        m = [median(c, key) for c in ("mild", "moderate", "severe")]
        assert (m == sorted(m)) if rising else (m == sorted(m, reverse=True)), (key, m)
        assert len(set(m)) == 3, (key, m)
    tremulous = {c: [max(v["patient.tremor.amplitude"]) for v in by[c] if max(v["patient.tremor.amplitude"]) > 0]
                 for c in by}
    assert not tremulous["mild"]
    share = {c: len(tremulous[c]) / len(by[c]) for c in by}
    assert 0 < share["moderate"] < share["severe"] < 0.25, share
    assert np.median(tremulous["moderate"]) < np.median(tremulous["severe"])
    delays = [sc["patient.spasticity.delay"] for _, sc in patients]
    assert 0.025 <= min(delays) and max(delays) <= 0.05
    assert all(v["patient.adaptation.model"] == "one_state" and first(v, "patient.adaptation.retention") < 1
               for _, sc in patients for v in [sc.values])


def test_a_fraction_gives_a_distribution_to_that_share_of_a_class_and_keeps_the_others_stream(tmp_path):
    """``fraction: p`` draws the parameter for about p of the class (a binomial bound over 2,000), the
    others keep the task's value (no tremor); the values after it in the stream are the same whichever
    way a patient's fraction falls (the value is drawn either way); a bad fraction is refused in a line."""
    path = tmp_path / "c.yaml"
    body = """cohort:
  classes:
    only:
      parameters:
        patient.tremor.amplitude: {{uniform: [0.05, 0.1]{extra}}}
        patient.voluntary.strength: {{uniform: [0.1, 0.9]}}
"""
    path.write_text(body.format(extra=", fraction: 0.3"))
    some = load_cohort(str(path))
    path.write_text(body.format(extra=", fraction: 1.0"))
    every = load_cohort(str(path))
    n = 2000
    draws = [some.draw(0, i)[1] for i in range(n)]
    given = [v for v in draws if "patient.tremor.amplitude" in v]
    assert abs(len(given) / n - 0.3) < 4 * (0.3 * 0.7 / n) ** 0.5
    assert all(0.05 <= a <= 0.1 for v in given for a in v["patient.tremor.amplitude"])
    for i in range(50):
        sc = some.patient(0, i)[1]
        if "patient.tremor.amplitude" not in draws[i]:
            assert sc["patient.tremor.amplitude"] == (0.0, 0.0)          # the task's: no tremor
        else:
            assert sc["patient.tremor.amplitude"] == draws[i]["patient.tremor.amplitude"]
    # a patient's later values do not depend on whether its tremor was given: fraction 0.3 and 1.0 draw
    # the same strengths, and the same amplitude wherever 0.3 gave one
    full = [every.draw(0, i)[1] for i in range(n)]
    assert [v["patient.voluntary.strength"] for v in draws] == [v["patient.voluntary.strength"] for v in full]
    assert all(v["patient.tremor.amplitude"] == w["patient.tremor.amplitude"] for v, w in zip(draws, full)
               if "patient.tremor.amplitude" in v)
    for bad, why in (("1.5", "fraction is the share"), ("true", "fraction is the share"), ("[0.1]", "fraction is the share")):
        path.write_text(body.format(extra=f", fraction: {bad}"))
        with pytest.raises(scenario.ScenarioError, match=why):
            load_cohort(str(path))


def test_a_batch_of_cohort_patients_equals_each_patient_run_alone(stroke):
    over = dict(benchmark.CONTROLLERS["error-based"], trials=2, dt=0.002, trial_period=2.5)
    scs = [stroke.patient(2, i, over)[1] for i in range(3)]
    for sc, got in zip(scs, simulate_batch(scs)):
        want = offline.simulate(sc)
        for a, b in zip(want.trials, got.trials):
            for k, v in a.to_json().items():
                w = b.to_json()[k]
                assert v == w, k                  # to the bit: a batch is elementwise arithmetic


def test_robot_work_beyond_the_lift_is_the_work_less_the_limbs_potential_energy(fast_cohort):
    """Unassisted (the robot commands G(q) alone) the robot's work is the lift, V(q(T)) − V(q(0)), to the
    rectangle rule's O(dt): the work beyond it is about zero; under a stiff robot it is the work less that
    lift exactly (the potential energy from robot.potential_energy, the start pose the task's)."""
    from aan_core import protocol as PR
    from aan_core.robot import link_constants, potential_energy
    stroke = load_cohort(fast_cohort)
    free = benchmark.run_chunk(stroke, 0, PR.UNASSISTED, 0, 3, 2)
    stiff = benchmark.run_chunk(stroke, 0, benchmark.CONTROLLERS["fixed"], 0, 3, 2)
    assert np.all(np.abs(free["assist_work"]) < 0.01 * np.abs(free["robot_work"]) + 1e-3), free["assist_work"]
    over = dict(benchmark.CONTROLLERS["fixed"], trials=2)
    for i in range(3):
        sc = stroke.patient(0, i, over)[1]
        k = link_constants(sc.robot)
        for n, t in enumerate(offline.simulate(sc).trials):
            lift = potential_energy(k, *t.final_position) - potential_energy(k, *sc.initial_state[0])
            assert stiff["assist_work"][i, n] == pytest.approx(t.robot_work - lift, rel=1e-12, abs=1e-12)
            assert lift > 0.5 and stiff["robot_work"][i, n] > stiff["assist_work"][i, n]


def test_a_chunk_gives_its_patients_what_any_other_chunking_gives(fast_cohort):
    c = load_cohort(fast_cohort)
    whole = benchmark.run_chunk(c, 4, benchmark.CONTROLLERS["minimal"], 0, 5, 1)
    part = benchmark.run_chunk(c, 4, benchmark.CONTROLLERS["minimal"], 3, 5, 1)
    assert part["classes"] == whole["classes"][3:]
    for k in benchmark.METRICS:
        assert np.array_equal(part[k], whole[k][3:], equal_nan=True), k


def test_patients_with_their_own_rest_and_open_ranges(tmp_path):
    """A class may vary what others keep fixed (each patient's rest its own, whatever its chunk's), and
    a draw is clipped inside an open end of a parameter's range."""
    path = tmp_path / "c.yaml"
    path.write_text("""cohort:
  parameters: {patient.adaptation.model: one_state, patient.tremor.seed: 42, trial_period: 1.0, dt: 0.002}
  classes:
    tired:
      parameters:
        patient.fatigue.rate: {uniform: [0.02, 0.05]}
        patient.fatigue.rest: {uniform: [1.0, 20.0]}
        patient.voluntary.duration: {normal: [0.5, 1.0]}
        patient.voluntary.rom: {normal: [1.0, 0.5]}
""")
    c = load_cohort(str(path))
    for i in range(40):
        _, sc = c.patient(0, i)                           # every draw valid: clipped into [0.01, 1e5] and [0, 1]
        assert sc["patient.voluntary.duration"] >= 0.01 and sc["patient.tremor.seed"] == 42
    # an open end (patient.max_torque > 0): a draw below it lands just inside
    rng = np.random.default_rng(0)
    assert all(cohort._sample("patient.max_torque", {"normal": [-1.0, 1e-3]}, rng) > 0.0 for _ in range(5))
    whole = benchmark.run_chunk(c, 0, benchmark.CONTROLLERS["fixed"], 0, 4, 2)
    for i in range(4):
        alone = benchmark.run_chunk(c, 0, benchmark.CONTROLLERS["fixed"], i, i + 1, 2)
        for k in benchmark.METRICS:
            assert np.array_equal(alone[k][0], whole[k][i], equal_nan=True), (i, k)


def test_a_class_that_can_draw_a_refused_patient_is_refused_when_loaded(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("""cohort:
  classes:
    common: {share: 0.999}
    rare:
      share: 0.001
      parameters: {patient.max_torque: {uniform: [10.0, 2000.0]}}
""")
    with pytest.raises(scenario.ScenarioError, match="class 'rare': a patient it can draw is refused.*limits.patient_torque"):
        load_cohort(str(path))


def test_the_task_refuses_a_reference_away_from_the_start_and_an_unstable_fatigue_step():
    with pytest.raises(scenario.ScenarioError, match="reference.start"):
        scenario.load("benchmark-reach", {"reference.start": (0.1, 0.0)})
    with pytest.raises(scenario.ScenarioError, match="patient.fatigue.drive"):
        scenario.load("benchmark-reach", {"patient.fatigue.rate": 0.01, "patient.fatigue.drive": 1000.0})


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


def test_the_command_prints_a_table_writes_json_figures_and_an_exported_patient(fast_cohort, tmp_path, capsys):
    from PIL import Image
    out, plots = tmp_path / "b.json", tmp_path / "plots"
    rc = benchmark.main([fast_cohort, "--patients", "4", "--trials", "1", "--scheduler", "none", "--chunk", "2",
                         "--controllers", "fixed,error-based", "--json", str(out), "--plot", str(plots)])
    assert rc == 0
    text = capsys.readouterr().out
    assert "RMS error (rad)" in text and "error-based" in text and "class " in text
    doc = json.loads(out.read_text())
    assert doc["patients"] == 4 and doc["trials"] == 1 and set(doc["controllers"]) == {"fixed", "error-based"}
    assert len(doc["patients_metrics"]["fixed"]["rms_error"]) == 4
    assert {p.name for p in plots.iterdir()} == {"learning_curves.png", "classes.png", "participation_error.png"}
    for png in plots.iterdir():             # each figure carries the JSON's reproducibility record
        assert json.loads(Image.open(png).text["Description"]) == doc["record"], png.name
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


def test_a_trial_the_controller_could_not_keep_in_hand_is_counted_as_faulted(stroke):
    over = dict(benchmark.CONTROLLERS["fixed"], trials=1)
    _, sc = stroke.patient(0, 1, over)
    ok = offline.simulate(sc)
    assert benchmark._value(ok.trials[0], "fault", sc) == 0.0
    # the same patient with the controller's own saturation low enough to be reached
    tight = sc.replace(limits__command_torque=(2.0, 2.0))
    bad = offline.simulate(tight)
    assert bad.trials[0].max_abs_torque == 2.0 and benchmark._value(bad.trials[0], "fault", tight) == 1.0


def test_the_json_carries_a_reproducibility_record(tmp_path, capsys):
    """(The figures carry the same: the command's test above.)"""
    import hashlib
    import subprocess
    from pathlib import Path

    # a cohort file of our own, hashed here from its bytes
    mine = tmp_path / "my-cohort.yaml"
    mine.write_bytes(cohort.cohort_path("stroke").read_bytes() + b"# a copy\n")
    out = tmp_path / "b.json"
    argv = [str(mine), "--patients", "2", "--trials", "1", "--scheduler", "none", "--controllers", "fixed",
            "--seed", "7", "--json", str(out)]
    assert benchmark.main(argv) == 0
    rec = json.loads(out.read_text())["record"]
    assert set(rec) >= {"commit", "dirty", "package_versions", "cohort_file_sha256", "seed", "argv"}
    assert rec["cohort_file_sha256"] == hashlib.sha256(mine.read_bytes()).hexdigest()
    assert rec["seed"] == 7 and rec["argv"] == argv
    shipped = Path(str(benchmark.CONTROLLERS_FILE))     # none given: the shipped file's hash, read here
    assert rec["controllers_file_sha256"] == hashlib.sha256(shipped.read_bytes()).hexdigest()
    assert rec["protocol_file"] is None and rec["protocol_file_sha256"] is None
    versions = rec["package_versions"]
    assert versions["numpy"] == np.__version__ and {"scipy", "aan_core"} <= set(versions)
    root = Path(benchmark.__file__).resolve().parents[3]
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout.strip()
    except OSError:
        head = ""
    if head:
        assert rec["commit"] == head and isinstance(rec["dirty"], bool)
    else:
        assert rec["commit"] is None


def test_the_record_without_git_says_null_and_raises_nothing(tmp_path, monkeypatch):
    f = tmp_path / "c.yaml"
    f.write_bytes(b"x")
    monkeypatch.setenv("PATH", str(tmp_path))          # no git on the PATH
    rec = benchmark.record(f, 3, ["c.yaml"])
    assert rec["commit"] is None and rec["dirty"] is None
    import hashlib
    assert rec["cohort_file_sha256"] == hashlib.sha256(b"x").hexdigest()


# --- the fair comparison: paired statistics, seeds, sweeps -------------------------------------------

@pytest.fixture(scope="module")
def fast_cohort(tmp_path_factory):
    """The stroke cohort at 2 ms and 2.5-s trials (the 2-s reach whole, test_protocol's FAST), so that a
    command of a few patients takes about a second."""
    text = cohort.cohort_path("stroke").read_text().replace(
        "    patient.adaptation.model: one_state\n",
        "    patient.adaptation.model: one_state\n    dt: 0.002\n    trial_period: 2.5\n")
    path = tmp_path_factory.mktemp("cohort") / "fast.yaml"
    path.write_text(text)
    return str(path)


def test_every_metric_has_a_stated_direction_and_the_bounded_ones_are_shares():
    assert set(benchmark.BETTER) == set(benchmark.METRICS)
    assert set(benchmark.BOUNDED) == {"work_share", "participation"}
    assert all(benchmark.BETTER[k] == stats.HIGHER for k in benchmark.BOUNDED)


def test_several_seeds_pool_the_concatenation_of_each_seeds_run(fast_cohort):
    c = load_cohort(fast_cohort)
    ctl = {"error-based": benchmark.CONTROLLERS["error-based"]}
    both = benchmark.run(c, ctl, 2, 1, seed=[3, 4], scheduler="none", stream=None)
    alone = [benchmark.run(c, ctl, 2, 1, seed=s, scheduler="none", stream=None) for s in (3, 4)]
    assert both["seeds"] == [3, 3, 4, 4] and both["classes"] == alone[0]["classes"] + alone[1]["classes"]
    for m in benchmark.METRICS:
        assert np.array_equal(both["error-based"][m], np.concatenate([r["error-based"][m] for r in alone]),
                              equal_nan=True), m


def test_the_pooled_paired_difference_is_over_the_concatenated_patients():
    rng = np.random.default_rng(2)
    res = {"classes": ["mild", "severe", "mild", "mild", "severe", "mild"], "seeds": [3, 3, 3, 4, 4, 4]}
    for c in ("fixed", "other"):
        res[c] = {k: rng.uniform(0.0, 1.0, (6, 2)) for k in benchmark.METRICS}
    pc = benchmark.paired_comparison(res, ["fixed", "other"], "fixed", 3, resamples=200)
    assert pc["pooled"] and pc["seeds"] == [3, 4] and pc["groups"] == {"all": 6, "mild": 4, "severe": 2}
    d = res["other"]["rms_error"].mean(axis=1) - res["fixed"]["rms_error"].mean(axis=1)
    got = pc["comparisons"]["other"]["all"]["rms_error"]
    assert got["median"] == pytest.approx(np.median(d), rel=1e-12) and got["n"] == 6
    assert pc["comparisons"]["other"]["severe"]["rms_error"]["median"] == pytest.approx(np.median(d[[1, 4]]))
    assert pc["per_seed"]["4"]["other"]["all"]["rms_error"]["median"] == pytest.approx(np.median(d[3:]))


def test_a_sweep_runs_one_variant_per_value_with_the_gain_the_controller_ran(fast_cohort):
    known = benchmark.CONTROLLERS
    ctl, records = benchmark.sweep_variants(known, {"fixed": known["fixed"], "minimal": known["minimal"]},
                                            ["fixed=10,40", "error-based=2,8"])
    assert list(ctl) == ["fixed@10", "fixed@40", "minimal", "error-based@2", "error-based@8"]
    assert records[0] == {"controller": "fixed", "parameter": "fixed.stiffness", "values": [10.0, 40.0],
                          "variants": ["fixed@10", "fixed@40"]}
    assert ctl["error-based@8"]["error_based.gain"] == 8.0
    # the default reference: fixed; swept, its variant at the file's own K = 50 I; else the first
    assert benchmark.default_reference(ctl, known) == "fixed@10"
    at50, _ = benchmark.sweep_variants(known, {"minimal": known["minimal"]}, ["fixed=10,50"])
    assert known["fixed"]["fixed.stiffness"] == (50.0, 0.0, 0.0, 50.0)
    assert benchmark.default_reference(at50, known) == "fixed@50"
    assert ctl["error-based@8"]["error_based.forgetting"] == known["error-based"]["error_based.forgetting"]
    run = benchmark.run(load_cohort(fast_cohort), {k: ctl[k] for k in ("fixed@10", "fixed@40")}, 3, 1,
                        scheduler="none", stream=None)
    assert np.all(run["fixed@10"]["stiffness"] == 10.0) and np.all(run["fixed@40"]["stiffness"] == 40.0)
    # the direction of "better", in physics: the stiffer spring tracks better, and leaves the patient less work
    pc = benchmark.paired_comparison(run, ["fixed@10", "fixed@40"], "fixed@10", 0, resamples=200)
    cell = pc["comparisons"]["fixed@40"]["all"]
    assert cell["rms_error"]["better"] == 1.0 and cell["work_share"]["worse"] == 1.0


def test_the_command_reports_paired_seeds_sweep_and_the_front(fast_cohort, tmp_path, capsys):
    out = tmp_path / "b.json"
    argv = [fast_cohort, "--patients", "3", "--trials", "1", "--scheduler", "none", "--controllers",
            "fixed,error-based", "--seeds", "2", "--seed", "5", "--sweep", "fixed=5,10,40", "--match-error", "0.05",
            "--resamples", "300", "--json", str(out)]
    assert benchmark.main(argv) == 0
    text = capsys.readouterr().out
    doc = json.loads(out.read_text())
    assert doc["seeds"] == [5, 6] and doc["patient_seeds"] == [5, 5, 5, 6, 6, 6] and doc["reference"] == "fixed@5"
    rec = doc["record"]
    assert rec["seeds"] == [5, 6] and rec["reference"] == "fixed@5" and rec["match_error"] == 0.05
    (sweep,) = rec["sweep"]
    assert sweep["controller"] == "fixed" and sweep["parameter"] == "fixed.stiffness"
    asked = [v for v in sweep["values"] if v in (5.0, 10.0, 40.0)]
    assert asked == [5.0, 10.0, 40.0] and sweep["values"] == sorted(sweep["values"])      # the tuned in order
    assert set(doc["paired"]["comparisons"]) == set(doc["controllers"]) - {"fixed@5"} and doc["paired"]["pooled"]
    assert {"fixed@10", "fixed@40", "error-based"} <= set(doc["paired"]["comparisons"])
    assert "paired against fixed@5" in text and "pooled over seeds 5, 6" in text and "per seed" in text
    # the front: the mean over the patients of each one's mean in-training error, from the per-patient rows
    rms = {c: np.mean(np.asarray(v["rms_error"]), axis=1) for c, v in doc["patients_metrics"].items()}
    assert [p["variant"] for p in doc["front"]["fixed"]] == sweep["variants"]
    assert doc["front"]["fixed"][-1]["training_error"] == pytest.approx(rms["fixed@40"].mean(), rel=1e-12)
    # matched: tuned on seed 5's patients (the first 3 rows) to 0.05 rad when the sweep brackets it, else the
    # swept value nearest it; chosen: the variant nearest 0.05 rad there
    calib = {c: rms[c][:3].mean() for c in doc["patients_metrics"] if c.startswith("fixed@")}
    want = min(calib, key=lambda c: abs(calib[c] - 0.05))
    (tuned,) = doc["matched"]["tuned"]
    assert (calib["fixed@5"] - 0.05) * (calib["fixed@40"] - 0.05) < 0 and tuned["bracketed"]   # K 5 to 40 I
    assert tuned["variant"] == want and calib[want] == pytest.approx(tuned["calibration_error"], rel=1e-12)
    assert (abs(calib[want] - 0.05) <= benchmark.TUNE_TOLERANCE * 0.05
            or tuned["steps"] == benchmark.TUNE_STEPS), (calib, tuned)
    assert 5.0 < tuned["value"] < 40.0 and f"tuned on the calibration patients in {tuned['steps']}" in text
    # only the tuned value joins the run (not the tuning's steps): every controller has its patients' rows
    assert set(doc["controllers"]) == set(doc["patients_metrics"]) and len(sweep["values"]) == 4
    assert doc["matched"]["chosen"]["fixed"]["variant"] == want and doc["matched"]["comparison_seeds"] == [6]
    assert doc["matched"]["paired"]["groups"]["all"] == 3
    # a bounded metric's cell: median [q1, q3] over patients of each patient's mean work share
    ws = np.mean(np.asarray(doc["patients_metrics"]["error-based"]["work_share"]), axis=1)
    q1, med, q3 = np.percentile(ws, [25, 50, 75])
    assert f"{med:.3f} [{q1:.3f}, {q3:.3f}]" in text.split("\n\n")[0]


def test_tuning_finds_the_gain_of_a_target_error_by_regula_falsi_and_says_when_it_cannot():
    """A controller whose mean error is 0.2 / v at gain v (a closed form): from the sweep 1, 2, 8 the tuning
    to 0.05 rad brackets (2, 8) and ends within the tolerance at v = 4 (to its 4 digits), each step a
    calibration run (seed 0's patients only, seed 1's at the end); 0.5 rad is outside the sweep's errors:
    nothing is run, said."""
    trials = 3
    def rows(v, n):
        return {"rms_error": np.full((n, trials), 0.2 / v)}
    values = [1.0, 2.0, 8.0]
    res = {"seeds": [0, 0, 1, 1], "classes": ["a"] * 4} | {f"x@{v:g}": rows(v, 4) for v in values}
    record = {"controller": "x", "parameter": "p", "values": list(values), "variants": [f"x@{v:g}" for v in values]}
    calls = []
    def run_variant(r, v, calibration_only):
        calls.append((v, calibration_only))
        return f"x@{v:g}", rows(v, 2 if calibration_only else 4)
    (t,) = benchmark.tune_to_error(res, [record], 0.05, run_variant)
    assert t["bracketed"] and abs(t["calibration_error"] - 0.05) <= benchmark.TUNE_TOLERANCE * 0.05
    assert t["value"] == pytest.approx(4.0, rel=2e-3) and t["variant"] in res and t["variant"] in record["variants"]
    assert all(c for _, c in calls[:-1]) and calls[-1] == (t["value"], False) and t["steps"] == len(calls) - 1
    assert 1 <= t["steps"] <= benchmark.TUNE_STEPS
    calls.clear()
    (u,) = benchmark.tune_to_error(res, [dict(record)], 0.5, run_variant)
    assert not u["bracketed"] and u["value"] is None and not calls


@pytest.mark.parametrize("argv, why", [
    (["stroke", "--sweep", "nope=1,2"], "unknown controller 'nope'"),
    (["stroke", "--sweep", "fixed=a,b"], "expected CONTROLLER=V1,V2"),
    (["stroke", "--sweep", "fixed=10,10"], "a value is given twice"),
    (["stroke", "--sweep", "fixed=1e9"], "out of range"),
    (["stroke", "--sweep", "fixed:error_based.gain=1"], "belong(s) to another law"),
    (["stroke", "--reference", "nope"], "reference 'nope' is not among the controllers run"),
    (["stroke", "--controllers", "fixed,minimal", "--sweep", "fixed=10,20", "--reference", "fixed"],
     "reference 'fixed' is swept: name one of its variants (fixed@10, fixed@20)"),
    (["stroke", "--match-error", "0.05"], "--match-error E needs --sweep"),
    (["stroke", "--export", "1", "--out", "x.yaml", "--controllers", "fixed", "--seeds", "2"], "neither --sweep nor --seeds"),
])
def test_bad_comparison_arguments_get_one_line_and_exit_2(capsys, argv, why):
    assert benchmark.main(argv) == 2
    err = capsys.readouterr().err
    assert why in err and err.count("\n") == 1 and "Traceback" not in err


def test_the_figures_take_more_controllers_than_a_colour_cycle_has(tmp_path, monkeypatch):
    """Eleven controllers (a sweep makes them quickly): the box plots' colours once ran out at ten (the
    figures drawn, not written: the error was in the drawing)."""
    saved = []
    monkeypatch.setattr(benchmark, "_save", lambda fig, path, rec: saved.append(path))
    rng = np.random.default_rng(0)
    names = [f"fixed@{k}" for k in range(1, 12)]
    res = {"classes": ["mild", "severe", "mild"], "seeds": [0, 0, 0]}
    for c in names:
        res[c] = {k: rng.uniform(0.0, 1.0, (3, 2)) for k in benchmark.METRICS}
    ctl = {c: {"controller.law": "fixed"} for c in names}
    fr = benchmark.front(benchmark.summarise(res, ctl), [{"controller": "fixed", "values": list(range(1, 12)),
                                                          "variants": names}])
    paths = benchmark.plot(res, benchmark.summarise(res, ctl), ctl, str(tmp_path), None, fr)
    assert [p.rsplit("/", 1)[1] for p in paths] == ["learning_curves.png", "classes.png", "participation_error.png",
                                                    "front.png"] and saved == paths
