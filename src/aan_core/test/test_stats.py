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
    own = lambda cell: {k: v for k, v in cell.items() if k != "q"}     # noqa: E731 (q is the table's)
    assert one == again and set(one) == {"a", "b"}
    assert all(own(alone["b"][g]["e"]) == own(one["b"][g]["e"]) for g in groups)
    assert one["a"]["half"]["e"]["n"] == 15
    # each cell's bootstrap draws from the benchmark's seed and the cell's names
    want = ST.paired(values["a"]["e"][:15], ref[:15], ST.LOWER, ST.cell_rng(7, "a", "half", "e"), resamples=500)
    assert own(one["a"]["half"]["e"]) == want
    draws = lambda *k: ST.cell_rng(*k).integers(0, 2**32, 4).tolist()
    assert draws(7, "a", "half", "e") == draws(7, "a", "half", "e") != draws(8, "a", "half", "e")
    assert draws(7, "a", "half", "e") != draws(7, "b", "half", "e")
    with pytest.raises(ValueError, match="reference 'nope'"):
        ST.compare(values, "nope", groups, {"e": ST.LOWER}, seed=7)


def test_the_signed_rank_p_of_n_differences_of_one_sign_is_two_over_two_to_the_n():
    """Exact null distribution: each of the 2^n sign patterns equally likely; all n positive (or all
    negative) is the most extreme, so the two-sided p is 2 / 2^n."""
    for n in (5, 8, 10):
        assert ST.signed_rank_p(np.arange(1.0, n + 1)) == pytest.approx(2 / 2 ** n, rel=1e-12)
        assert ST.signed_rank_p(-np.arange(1.0, n + 1)) == pytest.approx(2 / 2 ** n, rel=1e-12)
    assert ST.signed_rank_p(np.zeros(4)) == 1.0 and ST.signed_rank_p(np.array([])) is None
    # zero differences are dropped before ranking: six values, one of them 0, are the five others' test
    assert ST.signed_rank_p(np.array([0.0, 1.0, 2.0, 3.0, 4.0, 5.0])) == pytest.approx(2 / 2 ** 5, rel=1e-12)


def test_the_tables_q_is_benjamini_hochberg_by_hand():
    """p = 0.01, 0.04, 0.03, 0.2 (m = 4): p_(k) m / k = 0.04, 0.06, 0.0533, 0.2 for the sorted
    0.01, 0.03, 0.04, 0.2, made monotone from the top: q = 0.04, 0.0533, 0.0533, 0.2."""
    cell = lambda p, d=ST.LOWER: {"p": p, "direction": ST.DIRECTION_WORDS[d]}     # noqa: E731
    table = {"a": {"all": {"e": cell(0.01), "w": cell(0.04)}, "mild": {"e": cell(None), "w": None}},
             "b": {"all": {"e": cell(0.03), "w": cell(0.2), "K": cell(1e-9, ST.NONE)}}}
    ST.adjust(table)
    q = [table["a"]["all"]["e"]["q"], table["a"]["all"]["w"]["q"], table["b"]["all"]["e"]["q"],
         table["b"]["all"]["w"]["q"]]
    assert q == pytest.approx([0.04, 0.16 / 3, 0.16 / 3, 0.2])          # m = 4: the undirected K is no claim
    assert table["a"]["mild"]["e"]["q"] is None and table["a"]["mild"]["w"] is None
    assert table["b"]["all"]["K"]["q"] is None


def test_a_table_of_no_differences_flags_few_cells_and_a_real_one_is_flagged():
    """20 controllers drawn like the reference (no true difference) and one shifted by 1 sd: under
    the null about 5 % of the raw p fall below 0.05, the adjusted q hardly ever; the shift is found."""
    rng = np.random.default_rng(3)
    n = 40
    ref = rng.normal(0, 1, n)
    values = {"ref": {"e": ref}} | {f"c{i}": {"e": ref + rng.normal(0, 1, n)} for i in range(20)}
    values["shifted"] = {"e": ref + rng.normal(1.0, 1, n)}
    table = ST.compare(values, "ref", {"all": np.ones(n, dtype=bool)}, {"e": ST.LOWER}, seed=1, resamples=200)
    null = [table[f"c{i}"]["all"]["e"] for i in range(20)]
    assert sum(c["q"] < 0.05 for c in null) <= 1
    assert table["shifted"]["all"]["e"]["q"] < 1e-3
    assert all(c["q"] >= c["p"] for c in null + [table["shifted"]["all"]["e"]])
    # the family is the whole table: each q is BH over all 21 cells' p, not the cell's own p
    cells = null + [table["shifted"]["all"]["e"]]
    from scipy.stats import false_discovery_control
    assert [c["q"] for c in cells] == pytest.approx(list(false_discovery_control([c["p"] for c in cells])))
    assert any(c["q"] > c["p"] for c in cells)
