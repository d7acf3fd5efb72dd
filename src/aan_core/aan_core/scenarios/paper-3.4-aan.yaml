# Sect. 3.4, Fig. 7 (solid): proposed law, w from the previous trial's final joint-1 angle, r* = 0.8 rad.
# ROS 2 parameter file: the same file configures the node graph (ros2 run ... --params-file) and
# ./rehab offline. Values shared by several nodes are under /**; every other key is read by its node, in
# any namespace (/**/<node>: -r __ns:=/finger1 runs the same experiment).
# Parameters not set here take the defaults listed in docs/parameters.md (src/aan_core/aan_core/params.py).
/**:
  ros__parameters:
    dt: 0.001
    trial_period: 10.0
    trials: 4
    reset_each_trial: true
/**/robot_sim:
  ros__parameters:
    initial:
      q: [3.0, 2.0]
      dq: [1.0, 0.0]
/**/aan_controller:
  ros__parameters:
    controller: {law: proposed, gamma: 0.01, initial_memory: [1.0, 0.0, 0.0, 1.0]}
    interaction_factor: {source: motion, initial: 0.4, motion_reference: 0.8, motion_signal: joint_angle, joint: 0}
/**/patient_emulator:
  ros__parameters:
    patient: {profile: constant, torque: [10.0, 0.0]}
