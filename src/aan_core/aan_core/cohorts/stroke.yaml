# A stroke cohort for ./rehab benchmark: three impairment classes of the benchmark-reach task's patient.
# Illustrative ranges, not fitted to a clinical data set; what each range stands for:
# - weakness twice: the strongest joint torque (patient.max_torque, N·m: what the closed-loop terms are
#   clipped to and what fatigue's load is a fraction of) and the gain of the patient's own tracking
#   (patient.voluntary.strength), both lower from mild to severe;
# - a shorter range of motion (the plan stops short), more spasticity (Feldman's lambda model as Levin &
#   Feldman 1994 apply it: a lower threshold, a higher gain) and faster fatigue (3CC-r: F in 1/s; Frey-Law,
#   Looft & Heitsman 2012 fit 0.0059-0.0182 1/s over healthy joints, the severe class tires faster still);
# - a stretch reflex answering the state 25-50 ms ago, the order of the upper limb's short- and
#   long-latency stretch reflexes (tens of ms), in every class;
# - tremor in a share of the moderate and severe classes only (fraction): movement disorders are rare after
#   stroke, and none is drawn for the mild class.
# Every patient learns effort over trials and forgets it (one_state), so a robot that does the task lets
# it slack.
cohort:
  scenario: benchmark-reach
  parameters:
    patient.adaptation.model: one_state
  classes:
    mild:
      share: 0.4
      parameters:
        patient.voluntary.strength: {uniform: [0.6, 0.9]}
        patient.max_torque: {uniform: [12.0, 18.0]}
        patient.voluntary.rom: {uniform: [0.85, 1.0]}
        patient.adaptation.retention: {uniform: [0.85, 0.95]}
        patient.adaptation.gain: {uniform: [3.0, 6.0]}
        patient.spasticity.gain: {uniform: [0.0, 1.0]}
        patient.spasticity.threshold: {normal: [0.7, 0.05]}
        patient.spasticity.delay: {uniform: [0.025, 0.05]}
        patient.fatigue.rate: {uniform: [0.002, 0.005]}
    moderate:
      share: 0.4
      parameters:
        patient.voluntary.strength: {uniform: [0.3, 0.6]}
        patient.max_torque: {uniform: [6.0, 12.0]}
        patient.voluntary.rom: {uniform: [0.6, 0.85]}
        patient.adaptation.retention: {uniform: [0.8, 0.9]}
        patient.adaptation.gain: {uniform: [2.0, 4.0]}
        patient.spasticity.gain: {uniform: [1.0, 4.0]}
        patient.spasticity.threshold: {normal: [0.55, 0.05]}
        patient.spasticity.delay: {uniform: [0.025, 0.05]}
        patient.tremor.amplitude: {uniform: [0.02, 0.1], fraction: 0.05}
        patient.tremor.frequency: {uniform: [4.0, 8.0]}
        patient.fatigue.rate: {uniform: [0.005, 0.01]}
    severe:
      share: 0.2
      parameters:
        patient.voluntary.strength: {uniform: [0.05, 0.3]}
        patient.max_torque: {uniform: [2.0, 6.0]}
        patient.voluntary.rom: {uniform: [0.3, 0.6]}
        patient.adaptation.retention: {uniform: [0.7, 0.85]}
        patient.adaptation.gain: {uniform: [1.0, 3.0]}
        patient.spasticity.gain: {uniform: [4.0, 10.0]}
        patient.spasticity.threshold: {normal: [0.4, 0.05]}
        patient.spasticity.delay: {uniform: [0.025, 0.05]}
        patient.tremor.amplitude: {uniform: [0.05, 0.2], fraction: 0.15}
        patient.tremor.frequency: {uniform: [4.0, 8.0]}
        patient.fatigue.rate: {uniform: [0.01, 0.02]}
