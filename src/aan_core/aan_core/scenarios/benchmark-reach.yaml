# The AAN benchmark's task (./rehab benchmark): a reach from rest to a goal in 2 s, then 2 s holding it,
# 10 trials. The robot carries the limb's weight (controller.feedforward: gravity) and the patient moves
# it: a virtual patient (patient.voluntary.*, patient.adaptation.*, ...; a cohort sets them per patient)
# tracks its own minimum-jerk plan to the goal, and the controller's reference is the same movement.
# The benchmark's controllers each change controller.* on top of this file.
/**:
  ros__parameters:
    dt: 0.001
    trial_period: 4.0
    trials: 10
    reset_each_trial: true
/**/robot_sim:
  ros__parameters:
    initial:
      q: [0.0, 0.0]
      dq: [0.0, 0.0]
/**/aan_controller:
  ros__parameters:
    reference: {kind: minimum_jerk, start: [0.0, 0.0], q: [0.8, 0.6], duration: 2.0}
    controller: {law: proposed, feedforward: gravity, gamma: 0.01, initial_memory: [1.0, 0.0, 0.0, 1.0]}
    interaction_factor: {source: fixed, initial: 0.4}
    # With gravity alone as feed-forward, -K s damps joint 2 by K itself: the sampled loop (torque held
    # over dt) is stable for K dt / M_eff < 2, M_eff = M22 - M12^2 / M11 (about 0.057 kg m^2 here), so
    # K below about 110 N m/rad at dt = 1 ms; the stiffness limit keeps every law at half of that.
    limits: {stiffness: 50.0}
/**/patient_emulator:
  ros__parameters:
    patient:
      profile: none
      max_torque: 20.0
      voluntary: {strength: 0.6, goal: [0.8, 0.6], duration: 2.0, stiffness: [30.0, 10.0], damping: [3.0, 1.0],
                  rom: 0.8}
      adaptation: {model: one_state, retention: 0.9, gain: 5.0}
