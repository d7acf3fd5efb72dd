# A stroke cohort for ./rehab benchmark: three impairment classes of the benchmark-reach task's patient.
# Illustrative ranges (not fitted to a clinical data set): weaker, shorter range of motion, more spastic,
# more tremor and faster fatigue from mild to severe. Every patient learns effort over trials and forgets
# it (one_state), so a robot that does the task lets it slack.
cohort:
  scenario: benchmark-reach
  parameters:
    patient.adaptation.model: one_state
  classes:
    mild:
      share: 0.4
      parameters:
        patient.voluntary.strength: {uniform: [0.6, 0.9]}
        patient.voluntary.rom: {uniform: [0.85, 1.0]}
        patient.adaptation.retention: {uniform: [0.85, 0.95]}
        patient.adaptation.gain: {uniform: [3.0, 6.0]}
        patient.spasticity.gain: {uniform: [0.0, 1.0]}
        patient.spasticity.threshold: {normal: [0.7, 0.05]}
        patient.tremor.amplitude: {uniform: [0.0, 0.05]}
        patient.tremor.frequency: {uniform: [4.0, 8.0]}
        patient.fatigue.rate: {uniform: [0.002, 0.005]}
    moderate:
      share: 0.4
      parameters:
        patient.voluntary.strength: {uniform: [0.3, 0.6]}
        patient.voluntary.rom: {uniform: [0.6, 0.85]}
        patient.adaptation.retention: {uniform: [0.8, 0.9]}
        patient.adaptation.gain: {uniform: [2.0, 4.0]}
        patient.spasticity.gain: {uniform: [1.0, 4.0]}
        patient.spasticity.threshold: {normal: [0.55, 0.05]}
        patient.tremor.amplitude: {uniform: [0.0, 0.1]}
        patient.tremor.frequency: {uniform: [4.0, 8.0]}
        patient.fatigue.rate: {uniform: [0.005, 0.01]}
    severe:
      share: 0.2
      parameters:
        patient.voluntary.strength: {uniform: [0.05, 0.3]}
        patient.voluntary.rom: {uniform: [0.3, 0.6]}
        patient.adaptation.retention: {uniform: [0.7, 0.85]}
        patient.adaptation.gain: {uniform: [1.0, 3.0]}
        patient.spasticity.gain: {uniform: [4.0, 10.0]}
        patient.spasticity.threshold: {normal: [0.4, 0.05]}
        patient.tremor.amplitude: {uniform: [0.05, 0.2]}
        patient.tremor.frequency: {uniform: [4.0, 8.0]}
        patient.fatigue.rate: {uniform: [0.01, 0.02]}
