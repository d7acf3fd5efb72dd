"""The paired statistics (aan_core.stats) against closed forms and hand computations."""
from __future__ import annotations

import math

import numpy as np
import pytest

from aan_core import stats as ST


def test_the_ci_of_a_large_paired_shift_contains_it_excludes_zero_and_has_the_normal_median_width():
    """d ~ N(mu, sigma), n = 400: the sample median's standard error is sqrt(pi / 2) sigma / sqrt(n)
    (asymptotically, for a normal sample), so the 95 % interval spans about 2 * 1.96 of it."""
    mu, sigma, n = 0.5, 1.0, 400
    rng = np.random.default_rng(12)
    y = rng.normal(3.0, 5.0, n)                     # the patients' own spread, far larger than the shift
    x = y + rng.normal(mu, sigma, n)
    p = ST.paired(x, y, ST.LOWER, np.random.default_rng(0), resamples=2000)
    assert p["n"] == n and p["ci_low"] < mu < p["ci_high"]
    assert p["ci_low"] > 0                           # large against the noise: 0 is out
    width = 2 * 1.96 * math.sqrt(math.pi / 2) * sigma / math.sqrt(n)
    assert p["ci_high"] - p["ci_low"] == pytest.approx(width, rel=0.25)
    # paired: only x - y counts, not the patients' spread (y alone shifted by 100: the same interval)
    q = ST.paired(x + 100.0, y + 100.0, ST.LOWER, np.random.default_rng(0), resamples=2000)
    assert (q["ci_low"], q["ci_high"]) == pytest.approx((p["ci_low"], p["ci_high"]), abs=1e-9)


def test_the_interval_covers_the_true_median_about_95_percent_of_the_time():
    mu, n, reps = 0.3, 40, 200
    rng = np.random.default_rng(5)
    hits = zero_out = 0
    for _ in range(reps):
        d = rng.normal(mu, 1.0, n)
        lo, hi, _ = ST.median_ci(d, rng, resamples=999)
        hits += lo < mu < hi
        zero_out += lo > 0
    assert 0.88 <= hits / reps <= 0.99
    assert zero_out / reps < 0.9                     # a small shift (0.3 sd, n 40) is often not resolved


def test_d_z_and_the_moments_by_hand():
    d = np.array([1.0, 2.0, 3.0, 6.0])              # mean 3, sd (ddof 1) sqrt((4 + 1 + 0 + 9) / 3)
    p = ST.paired(d, np.zeros(4), ST.NONE, np.random.default_rng(0), resamples=200)
    assert p["mean"] == pytest.approx(3.0) and p["sd"] == pytest.approx(math.sqrt(14 / 3))
    assert p["d_z"] == pytest.approx(3.0 / math.sqrt(14 / 3)) and p["median"] == pytest.approx(2.5)
    assert ST.d_z([2.0, 2.0, 2.0]) is None and ST.d_z([1.0]) is None


@pytest.mark.parametrize("direction, better, worse", [(ST.LOWER, 1 / 4, 2 / 4), (ST.HIGHER, 2 / 4, 1 / 4),
                                                      (ST.NONE, None, None)])
def test_better_counts_patients_in_the_metrics_direction(direction, better, worse):
    x, y = np.array([1.0, 2.0, 4.0, 5.0]), np.array([2.0, 2.0, 1.0, 1.0])     # d = -1, 0, +3, +4
    p = ST.paired(x, y, direction, np.random.default_rng(0), resamples=200)
    assert p["better"] == better and p["worse"] == worse
    assert p["direction"] == ST.DIRECTION_WORDS[direction]


def test_pairs_with_a_missing_side_are_left_out_and_degenerate_cases_are_said():
    x = np.array([1.0, np.nan, 3.0, 4.0])
    y = np.array([0.0, 1.0, np.inf, 3.0])
    p = ST.paired(x, y, ST.LOWER, np.random.default_rng(0), resamples=200)
    assert p["n"] == 2 and p["median"] == 1.0 and p["ci_method"] == "degenerate"
    assert (p["ci_low"], p["ci_high"]) == (1.0, 1.0)
    one = ST.paired(np.array([2.0]), np.array([1.0]), ST.LOWER, np.random.default_rng(0))
    assert one["n"] == 1 and math.isnan(one["ci_low"]) and one["ci_method"] == "none"
    assert ST.paired(np.array([np.nan]), np.array([1.0]), ST.LOWER, np.random.default_rng(0)) is None
    with pytest.raises(ValueError, match="one shape"):
        ST.paired(np.zeros(3), np.zeros(4), ST.LOWER, np.random.default_rng(0))


def test_quartiles_by_hand():
    q = ST.quartiles([9, 1, 5, 3, 7, 2, 8, 4, 6, np.nan])       # 1..9: median 5, quartiles 3 and 7
    assert q == {"n": 9, "median": 5.0, "q1": 3.0, "q3": 7.0}
    assert ST.quartiles([np.nan]) is None


def test_compare_is_deterministic_and_a_cell_does_not_depend_on_the_others():
    rng = np.random.default_rng(1)
    ref = rng.normal(0, 1, 30)
    values = {"ref": {"e": ref}, "a": {"e": ref + rng.normal(0.2, 0.5, 30)},
              "b": {"e": ref + rng.normal(-0.2, 0.5, 30)}}
    groups = {"all": np.ones(30, dtype=bool), "half": np.arange(30) < 15}
    one = ST.compare(values, "ref", groups, {"e": ST.LOWER}, seed=7, resamples=500)
    again = ST.compare(values, "ref", groups, {"e": ST.LOWER}, seed=7, resamples=500)
    alone = ST.compare({"b": values["b"], "ref": values["ref"]}, "ref", groups, {"e": ST.LOWER}, seed=7,
                       resamples=500)
    assert one == again and alone["b"] == one["b"] and set(one) == {"a", "b"}
    assert one["a"]["half"]["e"]["n"] == 15
    # each cell's bootstrap draws from the benchmark's seed and the cell's names
    want = ST.paired(values["a"]["e"][:15], ref[:15], ST.LOWER, ST.cell_rng(7, "a", "half", "e"), resamples=500)
    assert one["a"]["half"]["e"] == want
    draws = lambda *k: ST.cell_rng(*k).integers(0, 2**32, 4).tolist()
    assert draws(7, "a", "half", "e") == draws(7, "a", "half", "e") != draws(8, "a", "half", "e")
    assert draws(7, "a", "half", "e") != draws(7, "b", "half", "e")
    with pytest.raises(ValueError, match="reference 'nope'"):
        ST.compare(values, "nope", groups, {"e": ST.LOWER}, seed=7)
