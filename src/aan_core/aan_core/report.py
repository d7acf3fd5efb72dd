"""Human-readable tables and paper-style figures of a run summary (the ``--json`` dict)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .paper import reported


def _rel(ours: float, paper: float) -> str:
    if paper == 0.0:
        return f"{ours - paper:+.3f}" if abs(ours) >= 5e-4 else "   =  "
    return f"{100.0 * (ours - paper) / abs(paper):+.1f}%"


def fault(summary: dict) -> str | None:
    """What makes a run's numbers not the law's, in one line, or None: the first trial whose velocity
    fault latched (from then on the controller held the robot, gravity and damping, whatever the law
    asked: a trial's error then measures the hold)."""
    faulted = [t["index"] for t in summary["trials"] if t.get("velocity_fault")]
    if not faulted:
        return None
    return (f"trial {faulted[0]}: the velocity fault latched (|dq| above limits.velocity): the controller held the "
            f"robot from then on, so trial{'s' if len(faulted) > 1 else ''} {', '.join(map(str, faulted))} "
            f"measure{'' if len(faulted) > 1 else 's'} the hold, not the law")


def departures(summary: dict) -> tuple[list, int | None]:
    """What made a session's trials depart from its scenario while it ran, in lines, and the first trial
    that departed (None: none did): parameters a therapist set between trials (``changed_between_trials``)
    and trials that ran other than T (``trial_periods_s``)."""
    between = summary.get("changed_between_trials") or {}
    periods = summary.get("trial_periods_s") or {}
    lines = []
    if between:
        lines.append("changed between trials: " + "; ".join(
            f"from trial {t}: " + ", ".join(f"{k} = {v}" for k, v in c.items()) for t, c in between.items()))
    if periods:
        lines.append("trials that ran other than T: " + ", ".join(f"trial {t}: {p:g} s" for t, p in periods.items()))
    first = min((int(t) for t in (*between, *periods)), default=None)
    return lines, first


def table(summary: dict) -> str:
    """Per-trial table beside the paper's numbers (relative difference, or absolute where the paper has 0);
    the paper's numbers only for the trials that ran the preset as it is."""
    changed = summary.get("changed_from_preset")
    ref = {} if changed else (reported(summary["scenario"]) or {})     # the paper's numbers are the preset's
    lines = [f"scenario {summary['scenario']}  mode {summary['mode']}  dt {summary['dt']} s  "
             f"T {summary['trial_period']} s"]
    if changed:
        lines.append(f"changed from the preset: {', '.join(changed)} (the paper's numbers, for the preset, are "
                     f"not shown)")
    departed, first = departures(summary)
    if departed and ref:
        departed[-1] += (f" (the paper's numbers, for the preset, are shown up to trial {first - 1})" if first > 1
                         else " (the paper's numbers, for the preset, are not shown)")
    lines += departed
    head = f"{'trial':>5} {'w':>6} | {'q_e1(T)':>8} {'paper':>7} {'diff':>7} | {'q_e2(T)':>8} {'paper':>7} {'diff':>7}" \
           f" | {'mean tau1':>9} {'paper':>6} | {'mean K11':>8} {'K12':>6} {'K22':>6} | {'cost V':>8}"
    lines += [head, "-" * len(head)]
    pe = ref.get("tracking_error")
    pt = ref.get("mean_interaction_torque")
    for k, t in enumerate(summary["trials"]):
        if first is not None and t["index"] >= first:      # from here on not the preset's experiment
            pe = pt = None
        e = t["tracking_error"]
        w = "  -   " if t["w"] is None else f"{t['w']:6.3f}"
        row = f"{t['index']:>5} {w} |"
        for c in range(2):
            if pe and k < len(pe):
                row += f" {e[c]:8.4f} {pe[k][c]:7.3f} {_rel(e[c], pe[k][c]):>7} |"
            else:
                row += f" {e[c]:8.4f} {'':>7} {'':>7} |"
        tm = t["mean_interaction_torque"]          # None: not measured (shown as -, never as 0)
        row += (f" {tm[0]:9.3f} " if tm is not None else f" {'-':>9} ") + (
            f"{pt[k][0]:6.3f}" if pt and k < len(pt) else f"{'':>6}") + " |"
        K = t["mean_stiffness"]
        row += f" {K[0][0]:8.3f} {K[0][1]:6.3f} {K[1][1]:6.3f} | {t['cost']:8.2f}"
        lines.append(row)
    pk = ref.get("final_mean_stiffness")
    if pk and summary["trials"] and first is None:
        K = summary["trials"][-1]["mean_stiffness"]
        lines.append("final mean K  ours  [{:.3f}, {:.3f}; {:.3f}, {:.3f}]".format(K[0][0], K[0][1], K[1][0], K[1][1]))
        lines.append("              paper [{:.3f}, {:.3f}; {:.3f}, {:.3f}]   diff K11 {}  K12 {}  K22 {}".format(
            pk[0][0], pk[0][1], pk[1][0], pk[1][1], _rel(K[0][0], pk[0][0]), _rel(K[0][1], pk[0][1]),
            _rel(K[1][1], pk[1][1])))
    if ref and first is None:
        lines.append("reproduced by our reading of the paper (README): " + (", ".join(ref["reproduces"]) or "none") +
                     "; the rest is shown, not chased")
    return "\n".join(lines)


def figures(traces: dict, name: str, out_dir: str | Path, trials: int) -> list[Path]:
    """Paper-style figures (Figs. 4-7): tracking error s, joint angles, stiffness, interaction torque.

    ``traces``: arrays ``t`` (s), ``trial`` (0-based), ``q``, ``s``, ``K`` (k11, k12, k22), ``tau_i``,
    ``tau_hat``, sampled within each trial. One line per trial against the trial's phase time.
    """
    # Imported here, not at the top: matplotlib costs a large part of a second of start-up, and only
    # --plot and the bag report's figures need it.
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t, trial = np.asarray(traces["t"]), np.asarray(traces["trial"]).astype(int)
    colors = plt.cm.viridis(np.linspace(0.0, 0.85, max(trials, 1)))
    panels = [
        ("tracking_error", "Filtered tracking error s", [("s", 0, "s₁"), ("s", 1, "s₂")], "s [rad/s]"),
        ("joint_angles", "Joint angles q", [("q", 0, "q₁"), ("q", 1, "q₂")], "q [rad]"),
        ("stiffness", "Stiffness K(t)", [("K", 0, "K₁₁"), ("K", 1, "K₁₂ = K₂₁"), ("K", 2, "K₂₂")], "K [N·m/rad]"),
        ("interaction_torque", "Interaction torque τᵢ (solid) and its estimate τ̂ᵢ (dashed)",
         [("tau_i", 0, "τᵢ₁"), ("tau_i", 1, "τᵢ₂")], "torque [N·m]"),
    ]
    paths = []
    for fname, title, series, ylabel in panels:
        fig, axes = plt.subplots(1, len(series), figsize=(4.2 * len(series), 3.4), squeeze=False)
        for ax, (key, col, label) in zip(axes[0], series):
            data = np.asarray(traces[key])
            for k in range(trials):
                m = trial == k
                if not m.any():
                    continue
                tp = t[m] - t[m][0]
                ax.plot(tp, data[m, col], color=colors[k], lw=1.2, label=f"trial {k + 1}")
                if key == "tau_i" and "tau_hat" in traces:
                    ax.plot(tp, np.asarray(traces["tau_hat"])[m, col], color=colors[k], lw=1.0, ls="--")
            ax.set_title(label)
            ax.set_xlabel("time in trial [s]")
            ax.set_ylabel(ylabel)
            ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=8)
        fig.suptitle(f"{name}: {title}")
        fig.tight_layout()
        path = out / f"{name}_{fname}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        paths.append(path)
    return paths
