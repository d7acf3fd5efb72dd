# A therapy session's dose for ./rehab benchmark COHORT --protocol dose: 200 movements, the order of what
# a session of robot therapy gives (hundreds of repetitions), where fatigue and the slow process of
# learning show, against the 21 trials of `study`: a baseline, 180 training trials under the controller,
# unassisted probes right after them, and retention after a 60 s break. Illustrative counts, not a
# clinical protocol. docs/benchmark.md#protocols
protocol:
  blocks:
    - {condition: baseline, trials: 10}
    - {condition: training, trials: 180}
    - {condition: probe, trials: 5}
    - {condition: retention, trials: 5, rest: 60.0}
