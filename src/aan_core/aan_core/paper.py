"""Numbers reported in the paper (Sect. 3), per preset, to print beside ours.

``tracking_error``: per trial, rad; ``final_mean_stiffness``: mean K over the last trial, N·m/rad;
``mean_interaction_torque``: per trial, N·m. ``reproduces`` lists what our reading reaches (the readings, README);
the rest is shown with its difference and not chased.
"""
from __future__ import annotations

REPORTED = {
    "paper-3.1a": {
        "tracking_error": [[1.513, 0.0], [1.072, 0.0], [0.896, 0.0], [0.798, 0.0]],
        "final_mean_stiffness": [[13.048, 0.155], [0.155, 0.956]],
        "reproduces": ("tracking_error",),
    },
    "paper-3.1b": {
        "tracking_error": [[1.723, 0.0], [1.231, 0.0], [1.034, 0.0], [0.924, 0.0]],
        "final_mean_stiffness": [[11.237, 0.137], [0.137, 0.922]],
        "reproduces": ("tracking_error",),
    },
    "paper-3.2": {
        "tracking_error": [[0.759, 0.111], [0.460, 0.048], [0.865, 0.151], [1.167, 0.247]],
        "mean_interaction_torque": [[2.988, 0.0], [4.231, 0.0], [5.475, 0.0], [6.719, 0.0]],
        "final_mean_stiffness": [[4.333, 0.096], [0.096, 0.226]],
        "reproduces": ("mean_interaction_torque",),
    },
    "paper-3.3": {
        "tracking_error": [[0.094, 0.0], [0.032, 0.0], [0.013, 0.0], [0.002, 0.0]],
        "final_mean_stiffness": [[2.923, 0.3034], [0.304, 1.076]],
        "reproduces": (),
    },
    "paper-3.4-aan": {
        "tracking_error": [[1.513, 0.0], [1.666, 0.0], [1.348, 0.0], [1.131, 0.0]],
        "final_mean_stiffness": [[9.141, 0.117], [0.117, 0.406]],
        "reproduces": ("tracking_error",),
    },
    "paper-3.4-minimal": {
        "tracking_error": [[6.832, -0.640], [0.966, 0.0], [0.966, 0.0], [0.800, 0.0]],
        "final_mean_stiffness": [[12.501, 0.0], [0.0, 12.501]],
        "reproduces": ("final_mean_stiffness",),
    },
}


def reported(name: str) -> dict | None:
    return REPORTED.get(name)
