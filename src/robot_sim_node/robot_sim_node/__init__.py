"""Robot simulator node (the plant): the paper's two-link finger robot, RK4, owns simulated time."""
