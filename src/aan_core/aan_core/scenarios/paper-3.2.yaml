# Sect. 3.2, Fig. 5: triangle interaction torque growing each trial; w from the previous trial's mean torque.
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
# tau* is not given in the paper; 4.0 N·m lies between the first and second trials' means
# (2.988, 4.231), so K grows after trial 1 and softens once the mean exceeds tau*.
/**/aan_controller:
  ros__parameters:
    controller: {law: proposed, gamma: 0.01, initial_memory: [1.0, 0.0, 0.0, 1.0]}
    interaction_factor: {source: torque, initial: 0.4, torque_reference: 4.0, torque_signal: measured, joint: 0}
/**/patient_emulator:
  ros__parameters:
    patient:
      profile: triangle
      triangle: {slope: 0.5, offset: 0.5, direction: [1.0, 0.0], growth: trial_plus_one}
