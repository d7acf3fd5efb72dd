"""Paired statistics of a benchmark: each controller against a reference on the same patients.

Pure functions of numpy arrays (ROS-free, no benchmark state). A patient's value is one number per
controller (e.g. its mean RMS error over the trials, rad); the benchmark runs every controller on the same
patients (same cohort seed, same index), so controller and reference are *paired* by patient and their
difference ``d = x − y`` removes the between-patient spread that a ``mean ± sd`` of each keeps.

For each difference: its median with a bootstrap confidence interval of that median
(:func:`scipy.stats.bootstrap`, BCa, the percentile interval where BCa is undefined), the paired effect
size Cohen's ``d_z = mean(d) / sd(d)`` (ddof 1), and the fraction of patients where the controller is
better, in the metric's direction (:data:`LOWER`, :data:`HIGHER`). :func:`quartiles` summarises a bounded
metric (a share in [0, 1]) by median and quartiles, where ``mean ± sd`` can leave the bounds.

A table of comparisons is many tests at once (controllers × groups × metrics): each cell carries the
two-sided p of the Wilcoxon signed-rank test of its differences (:func:`scipy.stats.wilcoxon`) and, over
the table's cells with a direction of "better" (:func:`compare`: the claims; a metric without one, e.g.
the stiffness, which differs by design, is not in the family), the Benjamini-Hochberg adjusted ``q``
(:func:`scipy.stats.false_discovery_control`): a cell with q < 0.05 is a difference the table's false
discovery rate holds at 5 %; its interval is the cell's own (not widened for the family).
"""
from __future__ import annotations

import math
import warnings
import zlib

import numpy as np
from scipy import stats as _st

#: directions of "better": a lower value (an error), a higher value (participation); NONE: no direction
LOWER, HIGHER, NONE = -1, 1, 0
#: the words for a direction
DIRECTION_WORDS = {LOWER: "lower is better", HIGHER: "higher is better", NONE: "no better direction"}


def finite(x) -> np.ndarray:
    """``x`` as a 1-D float array without its NaN and ±inf."""
    x = np.asarray(x, dtype=float).ravel()
    return x[np.isfinite(x)]


def quartiles(x) -> dict | None:
    """``{"n", "median", "q1", "q3"}`` of the finite values of ``x`` ((n,), any unit; quartiles by
    :func:`numpy.percentile`'s linear interpolation); None when none is finite."""
    x = finite(x)
    if not x.size:
        return None
    q1, med, q3 = np.percentile(x, [25.0, 50.0, 75.0])
    return {"n": int(x.size), "median": float(med), "q1": float(q1), "q3": float(q3)}


def d_z(d) -> float | None:
    """Cohen's d_z of paired differences ``d`` ((n,)): mean(d) / sd(d), sd with ddof 1 (dimensionless).
    None with fewer than two values or sd = 0 (undefined or infinite)."""
    d = finite(d)
    if d.size < 2:
        return None
    sd = float(np.std(d, ddof=1))
    return float(np.mean(d)) / sd if sd > 0 else None


def median_ci(d, rng: np.random.Generator, confidence: float = 0.95, resamples: int = 9999) -> tuple:
    """The bootstrap ``confidence`` interval of the median of ``d`` ((n,), finite): ``(low, high, method)``,
    by :func:`scipy.stats.bootstrap` with ``resamples`` resamples drawn from ``rng``; ``method`` is ``BCa``, or
    ``percentile`` where BCa is undefined (e.g. most values tied), ``degenerate`` (every value equal: the
    interval is that value) or ``none`` (one value: NaN, NaN)."""
    d = np.asarray(d, dtype=float)
    if d.size < 2:
        return math.nan, math.nan, "none"
    if np.ptp(d) == 0:
        return float(d[0]), float(d[0]), "degenerate"
    for method in ("BCa", "percentile"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")        # BCa's degenerate-data warning: the percentile follows
            res = _st.bootstrap((d,), np.median, n_resamples=resamples, confidence_level=confidence,
                                method=method, vectorized=True, rng=rng)
        lo, hi = res.confidence_interval
        if math.isfinite(lo) and math.isfinite(hi):
            return float(lo), float(hi), method
    return math.nan, math.nan, "undefined"


def signed_rank_p(d) -> float | None:
    """The two-sided p of the Wilcoxon signed-rank test that the differences ``d`` ((n,), finite) are
    symmetric about 0: zero differences dropped first (``zero_method="wilcox"``), then the method
    :func:`scipy.stats.wilcoxon` chooses (``"auto"``: the exact distribution for small n, a permutation
    test for small n with ties, else the normal approximation; the pinned scipy's); 1.0 when every
    difference is 0, None with none."""
    d = np.asarray(d, dtype=float)
    if not d.size:
        return None
    if not np.any(d != 0):
        return 1.0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")            # scipy's small-sample and ties notices: the method is said
        return float(_st.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


def paired(x, y, better: int, rng: np.random.Generator, confidence: float = 0.95, resamples: int = 9999) -> dict | None:
    """The paired comparison of a controller's per-patient values ``x`` with the reference's ``y`` ((n,)
    each, the same patients in the same order, the metric's unit); a pair with a non-finite side is left out.

    Returns None when no pair is left, else ``{"n", "median", "ci_low", "ci_high", "ci_method", "mean",
    "sd", "d_z", "p", "better", "worse", "direction"}``: of ``d = x − y``, the median and its bootstrap CI
    (:func:`median_ci`), mean and sd (ddof 1), :func:`d_z`, :func:`signed_rank_p`; ``better`` / ``worse``: the fraction of the n
    patients where the controller is strictly better / worse than the reference in the direction
    ``better`` (:data:`LOWER`: d < 0 is better; :data:`HIGHER`: d > 0), None for :data:`NONE`."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1:
        raise ValueError(f"paired values need two arrays of one shape (n,), got {x.shape} and {y.shape}")
    if better not in DIRECTION_WORDS:
        raise ValueError(f"a direction is {LOWER} (lower is better), {HIGHER} or {NONE}, got {better!r}")
    ok = np.isfinite(x) & np.isfinite(y)
    d = x[ok] - y[ok]
    if not d.size:
        return None
    lo, hi, method = median_ci(d, rng, confidence, resamples)
    signed = d * better
    return {"n": int(d.size), "median": float(np.median(d)), "ci_low": lo, "ci_high": hi, "ci_method": method,
            "mean": float(np.mean(d)), "sd": float(np.std(d, ddof=1)) if d.size > 1 else 0.0, "d_z": d_z(d),
            "p": signed_rank_p(d), "better": None if better == NONE else float(np.mean(signed > 0)),
            "worse": None if better == NONE else float(np.mean(signed < 0)),
            "direction": DIRECTION_WORDS[better]}


def cell_rng(seed: int, *names: str) -> np.random.Generator:
    """A generator for one comparison, from the benchmark's ``seed`` and the comparison's names (the
    controller, the group, the metric) alone, so that a comparison's interval does not depend on which
    others are computed, or in which order (CRC-32 of each name: stable across processes)."""
    return np.random.default_rng([int(seed) & 0xFFFFFFFF, *(zlib.crc32(n.encode()) for n in names)])


def compare(values: dict, reference: str, groups: dict, directions: dict, seed: int,
            confidence: float = 0.95, resamples: int = 9999) -> dict:
    """Every controller of ``values`` but ``reference`` against it.

    ``values``: ``{controller: {metric: (n,) per-patient values}}``, the same n patients in the same order
    under every controller; ``groups``: ``{group: (n,) bool mask}`` (e.g. ``all`` and one per class);
    ``directions``: ``{metric: LOWER | HIGHER | NONE}``, the metrics compared. Returns
    ``{controller: {group: {metric: paired(...)}}}`` (:func:`paired`), each from :func:`cell_rng`, each
    with its ``q`` over every cell of the table (:func:`adjust`)."""
    if reference not in values:
        raise ValueError(f"reference {reference!r} is not among the controllers ({', '.join(values)})")
    ref = values[reference]
    out = {}
    for c, mine in values.items():
        if c == reference:
            continue
        out[c] = {g: {k: paired(np.asarray(mine[k])[m], np.asarray(ref[k])[m], directions[k],
                                cell_rng(seed, c, g, k), confidence, resamples)
                      for k in directions}
                  for g, m in groups.items()}
    return adjust(out)


def adjust(table: dict) -> dict:
    """``table`` (:func:`compare`'s form) with ``q`` in every cell: the Benjamini-Hochberg adjusted p
    over the cells with a p and a direction of "better" (:func:`scipy.stats.false_discovery_control`;
    the family is the table's claims); None in the others."""
    cells = [cell for by_group in table.values() for by_key in by_group.values() for cell in by_key.values()
             if cell is not None]
    tested = [c for c in cells if c["p"] is not None and c.get("direction") != DIRECTION_WORDS[NONE]]
    qs = _st.false_discovery_control([c["p"] for c in tested], method="bh") if tested else []
    for c in cells:
        c["q"] = None
    for c, q in zip(tested, qs):
        c["q"] = float(q)
    return table
