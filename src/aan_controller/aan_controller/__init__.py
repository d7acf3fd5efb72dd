"""Impedance controller with trial-wise stiffness updates (eq. 7) and the momentum-based Kalman force observer."""
