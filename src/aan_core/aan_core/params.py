"""The experiment's schema: every parameter of a scenario (name, type, unit, range, meaning, nodes).

The nodes declare their ROS parameters from it (with a ``ParameterDescriptor``), the scenario loader
validates YAML files against it, the core's dataclasses (``TwoLinkParams``, ``ControllerParams``,
``Reference``, ``PatientParams``, ``ObserverParams``) take their defaults from it (:func:`default`), the
batch runner its structural keys (``Param.structural``), and the documentation's parameter tables are
generated from it. Names are ROS parameter names (``robot.m1`` is ``robot: {m1: ...}`` in a parameter file).
Most parameters are declared here; the robot model's in :mod:`robot` and each control law's in its own
module of :mod:`laws` (whose names are ``controller.law``'s choices). The settings of a deployment (the
graph's mode, watchdogs, trial manager, recorder, live view) are not the experiment's: the ROS graph
declares them (``rehab_runtime.settings``) and extends :data:`CORE` with them; ``nodes`` names the
sections of a scenario file (a ROS 2 parameter file: one per node of the graph).
"""
from __future__ import annotations

from .laws import LAWS, law_params
from .robot import ROBOT_PARAMS
from .schema import ALL_CORE, CONTROLLER, MODEL, OBSERVER, PATIENT, ROBOT_SIM, Param, Schema  # noqa: F401
from .schema import param as _p

_ALL = ALL_CORE

PARAMS: tuple[Param, ...] = (
    # --- trial protocol (every node) ---
    _p("dt", "double", 0.001, "s", "Control and integration step (RK4, inputs held over a step)", _ALL,
       lo=1e-5, hi=0.1, structural=True),
    _p("trial_period", "double", 10.0, "s", "Length T of one training trial; a whole number of steps dt", _ALL,
       lo=0.0, hi=1e5, lo_open=True, structural=True),
    _p("trials", "int", 4, "", "Number of training trials (iterations)", _ALL, lo=1, hi=100000,
       structural=True),
    _p("reset_each_trial", "bool", True, "",
       "Reset the robot to initial.q, initial.dq at the start of every trial (as the paper's figures)", _ALL,
       structural=True),
    _p("joint_names", "string_array", ("joint1", "joint2"), "", "The two joints the graph controls: a JointState may carry more joints, in any order (the "
       "others are ignored); one without these two is rejected and counted", _ALL,
       length=2, structural=True),
    _p("metrics.sample_period", "double", 0.05, "s",
       "Sampling of trial means (interaction torque, stiffness): every sample_period from 0 to T, both ends",
       (CONTROLLER,), lo=0.0, hi=1e5, lo_open=True, structural=True),
    # --- robot model (plant, observer, controller): robot.ROBOT_PARAMS ---
    *ROBOT_PARAMS,
    _p("initial.q", "double_array", (3.0, 2.0), "rad", "Joint angles at the start of every trial", (ROBOT_SIM,),
       length=2, lo=-100.0, hi=100.0),
    _p("initial.dq", "double_array", (1.0, 0.0), "rad/s", "Joint velocities at the start of every trial", (ROBOT_SIM,),
       length=2, lo=-100.0, hi=100.0),
    # --- desired trajectory (controller) ---
    _p("reference.kind", "string", "constant", "",
       "Desired trajectory q_d: constant (the paper's goal state), sine about reference.q, or minimum_jerk from "
       "reference.start to reference.q over reference.duration (Flash & Hogan 1985; held at the goal after)",
       (CONTROLLER,), choices=("constant", "sine", "minimum_jerk"), structural=True),
    _p("reference.q", "double_array", (1.0, 0.0), "rad", "Goal joint angles q_d (the sine's centre)", (CONTROLLER,),
       length=2, lo=-100.0, hi=100.0),
    _p("reference.amplitude", "double_array", (0.0, 0.0), "rad", "Sine amplitude per joint", (CONTROLLER,),
       length=2, lo=0.0, hi=10.0),
    _p("reference.frequency", "double", 0.1, "Hz", "Sine frequency (phase restarts every trial)", (CONTROLLER,),
       lo=0.0, hi=50.0),
    _p("reference.start", "double_array", (0.0, 0.0), "rad",
       "minimum_jerk: the pose the movement starts from (the trial's initial.q)", (CONTROLLER,), length=2,
       lo=-100.0, hi=100.0),
    _p("reference.duration", "double", 2.0, "s", "minimum_jerk: the movement's duration D", (CONTROLLER,),
       lo=0.01, hi=1e5),
    # --- controller ---
    _p("controller.law", "string", "proposed", "",
       "The control law (one class each in aan_core.laws; docs/laws.md): " + "; ".join(
           f"{name}: {law.summary}" for name, law in LAWS.items()),
       (CONTROLLER,), choices=tuple(LAWS), structural=True),
    _p("controller.feedforward", "string", "model", "",
       "The law's feed-forward: model (eq. 3's M q''_r + C q'_r + G: the robot drives the reference motion itself) "
       "or gravity (G only: the robot carries the limb's weight, the patient moves it, -K s assists)",
       (CONTROLLER,), choices=("model", "gravity"), structural=True),
    # --- the laws' own parameters (laws.law_params: each law's PARAMS, in the order of LAWS) ---
    *law_params(),
    _p("interaction_factor.source", "string", "fixed", "",
       "How w_i is chosen each trial: fixed (Sect. 3.1), torque (sigmoid of the previous trial's mean "
       "interaction torque minus tau*, Sect. 2.2), motion (sigmoid of the previous trial's motion minus r*, "
       "Sect. 3.4)", (CONTROLLER,), choices=("fixed", "torque", "motion"), structural=True),
    _p("interaction_factor.initial", "double", 0.4, "", "w_1, the factor of trial 1 (and of every trial if fixed)",
       (CONTROLLER,), lo=0.0, hi=1.0, lo_open=True, hi_open=True, read_only=False, between_trials=True),
    _p("interaction_factor.torque_reference", "double", 4.0, "N·m",
       "tau*, the desired interaction torque (not given in the paper)", (CONTROLLER,), lo=-1e4, hi=1e4, read_only=False, between_trials=True),
    _p("interaction_factor.torque_signal", "string", "measured", "",
       "Interaction torque behind w_i: measured (the plant's interaction sensor) or estimated (the observer)",
       (CONTROLLER,), choices=("measured", "estimated"), structural=True),
    _p("interaction_factor.motion_reference", "double", 0.8, "rad", "r*, the allowable motion (Sect. 3.4)",
       (CONTROLLER,), lo=-100.0, hi=100.0, read_only=False, between_trials=True),
    _p("interaction_factor.motion_signal", "string", "joint_angle", "",
       "Motion behind w_i: joint_angle q(T) (reproduces Sect. 3.4) or tracking_error q_e(T), of the previous trial",
       (CONTROLLER,), choices=("joint_angle", "tracking_error"), structural=True),
    _p("interaction_factor.joint", "int", 0, "", "Joint (0-based) whose torque or motion drives w_i",
       (CONTROLLER,), lo=0, hi=1, structural=True),
    _p("interaction_factor.min", "double", 0.01, "", "Lower clamp of w_i (keeps eq. 7 finite)", (CONTROLLER,),
       lo=0.0, hi=1.0, lo_open=True, hi_open=True),
    _p("interaction_factor.max", "double", 0.99, "", "Upper clamp of w_i (keeps eq. 7 non-zero)", (CONTROLLER,),
       lo=0.0, hi=1.0, lo_open=True, hi_open=True),
    _p("limits.stiffness", "double", 1000.0, "N·m/rad",
       "Safety limit on the largest eigenvalue of K(t); K is scaled down (stays SPD) above it", (CONTROLLER,),
       lo=0.0, hi=1e6, lo_open=True),
    _p("limits.velocity", "double", 50.0, "rad/s",
       "Safety limit on |dq|; above it the controller latches a fault and commands gravity hold plus damping",
       (CONTROLLER,), lo=0.0, hi=1e4, lo_open=True),
    _p("limits.fault_damping", "double", 5.0, "N·m·s/rad", "Damping commanded after a velocity fault",
       (CONTROLLER,), lo=0.0, hi=1e4),
    _p("limits.command_torque", "double_array", (2000.0, 2000.0), "N·m",
       "The controller's own saturation per joint: a command is clipped to +/- this before it is sent",
       (CONTROLLER,), length=2, lo=0.0, hi=1e6, lo_open=True),
    _p("limits.torque", "double", 2000.0, "N·m",
       "Actuator saturation per joint: the plant clips the commanded torque to +/- this", (ROBOT_SIM,),
       lo=0.0, hi=1e6, lo_open=True),
    _p("protective_stop.stiffness", "double_array", (500.0, 100.0), "N·m/rad",
       "Protective stop (a category 2 stop): stiffness of the hold on the pose where the stop began, per "
       "joint; with gravity compensated, a patient's push tau settles the joint tau/stiffness from it",
       (ROBOT_SIM, CONTROLLER), length=2, lo=0.0, hi=1e6, lo_open=True, scenario=False),
    _p("protective_stop.damping", "double_array", (50.0, 6.0), "N·m·s/rad",
       "Protective stop: damping of the hold, per joint (about critical for the default robot and stiffness)",
       (ROBOT_SIM, CONTROLLER), length=2, lo=0.0, hi=1e6, lo_open=True, scenario=False),
    _p("protective_stop.max_offset", "double_array", (0.1, 0.1), "rad",
       "Protective stop: the held pose begins bumpless (the hold applies the torque being applied when it "
       "engages), at most this far from the pose at engagement, per joint",
       (ROBOT_SIM, CONTROLLER), length=2, lo=0.0, hi=10.0, scenario=False),
    _p("protective_stop.standstill_velocity", "double", 0.05, "rad/s",
       "Protective stop: standstill is |dq| below this on both joints (monitored and reported)",
       (ROBOT_SIM, CONTROLLER), lo=0.0, hi=100.0, lo_open=True, scenario=False),
    _p("protective_stop.velocity", "double", 100.0, "rad/s",
       "Real time: the plant latches its own protective stop when a joint's speed passes this (its own state, no "
       "network between measurement and hold; the controller's limits.velocity acts first, on states it gets late)",
       (ROBOT_SIM,), lo=0.0, hi=1e4, lo_open=True, scenario=False),
    _p("limits.max_ticks", "int", 100_000_000, "",
       "A run of more ticks than this (trials x (trial_period / dt + 1)) is refused before it starts, naming its "
       "size (a typo in trials or trial_period otherwise runs for days); raise it to run one that long", _ALL,
       lo=1, hi=10**15),
    _p("limits.patient_torque", "double", 1000.0, "N·m",
       "Plausibility bound: a patient joint torque beyond +/- this on a joint is rejected and counted, like NaN "
       "(and a scenario whose patient exceeds it is refused)", (ROBOT_SIM,), lo=0.0, hi=1e6, lo_open=True),
    _p("limits.handle_force", "double", 2000.0, "N",
       "Plausibility bound: a patient handle force of a magnitude beyond this is rejected and counted, like NaN "
       "(and a scenario whose patient exceeds it is refused)", (ROBOT_SIM,), lo=0.0, hi=1e6, lo_open=True),
    # --- observer ---
    _p("observer.A", "double_array", (0.0, 0.0, 0.0, 0.0), "1/s",
       "A of the interaction-torque model eq. (19), row-major 2x2", (OBSERVER,), length=4, lo=-1e4, hi=1e4),
    _p("observer.Q_tau", "double_array", (1.0e4, 0.0, 0.0, 1.0e4), "(N·m)²/s",
       "Q_tau, intensity of the torque model's noise (eq. 19), row-major 2x2 SPD", (OBSERVER,), length=4,
       lo=-1e9, hi=1e9),
    _p("observer.R_e", "double_array", (1.0e-2, 0.0, 0.0, 1.0e-2), "(kg·m²/s)²·s",
       "R_e, intensity of the momentum measurement noise (eq. 20), row-major 2x2 SPD", (OBSERVER,), length=4,
       lo=-1e9, hi=1e9),
    # --- patient ---
    _p("patient.profile", "string", "constant", "",
       "Interaction the patient applies: none, constant (Sects. 3.1/3.3/3.4), triangle (Sect. 3.2) or "
       "replay (a recorded joint torque)", (PATIENT,), choices=("none", "constant", "triangle", "replay"),
       structural=True),
    _p("patient.torque", "double_array", (10.0, 0.0), "N·m", "Constant joint interaction torque", (PATIENT,),
       length=2, lo=-1e4, hi=1e4),
    # --- virtual patient: closed-loop terms added to the profile (aan_core.virtual_patient) ---
    _p("patient.max_torque", "double", 20.0, "N·m",
       "The patient's strongest joint torque (maximal voluntary contraction): the closed-loop terms' sum is clipped to "
       "+/- this per joint, and fatigue's target load is the voluntary torque over it", (PATIENT,),
       lo=0.0, hi=1e4, lo_open=True),
    _p("patient.voluntary.strength", "double", 0.0, "",
       "s: the patient's own PD tracking of a minimum-jerk movement to patient.voluntary.goal, scaled by s "
       "(0: no voluntary movement)", (PATIENT,), lo=0.0, hi=1.0),
    _p("patient.voluntary.goal", "double_array", (0.0, 0.0), "rad",
       "The goal of the patient's movement (from the pose at the trial's start)", (PATIENT,), length=2,
       lo=-100.0, hi=100.0),
    _p("patient.voluntary.duration", "double", 2.0, "s", "The patient's planned movement time D", (PATIENT,),
       lo=0.01, hi=1e5),
    _p("patient.voluntary.stiffness", "double_array", (30.0, 10.0), "N·m/rad", "The patient's PD stiffness per joint",
       (PATIENT,), length=2, lo=0.0, hi=1e4),
    _p("patient.voluntary.damping", "double_array", (3.0, 1.0), "N·m·s/rad", "The patient's PD damping per joint",
       (PATIENT,), length=2, lo=0.0, hi=1e4),
    _p("patient.voluntary.rom", "double", 1.0, "",
       "Range of motion: the fraction of the movement the patient can plan (the plan stops there)", (PATIENT,),
       lo=0.0, hi=1.0),
    _p("patient.adaptation.model", "string", "none", "",
       "Trial-to-trial feed-forward effort u (N·m per joint, held over a trial) from the trial's mean error e to the "
       "full plan: one_state u' = f u + g e (Emken et al. 2007), two_state fast plus slow (Smith et al. 2006)",
       (PATIENT,), choices=("none", "one_state", "two_state"), structural=True),
    _p("patient.adaptation.initial", "double_array", (0.0, 0.0), "N·m",
       "u at trial 1: the effort the patient arrives with (two_state: in the slow process, a habit)", (PATIENT,),
       length=2, lo=-1e4, hi=1e4),
    _p("patient.adaptation.retention", "double", 0.9, "", "f of one_state (f < 1 forgets effort the robot makes "
       "unneeded: slacking)", (PATIENT,), lo=0.0, hi=1.0),
    _p("patient.adaptation.gain", "double", 5.0, "N·m/rad", "g: torque learnt per rad of mean error", (PATIENT,),
       lo=0.0, hi=1e4),
    _p("patient.adaptation.fast", "double_array", (0.92, 0.03), "", "two_state: (A_f, B_f) of the fast process "
       "(B times g per rad; Smith et al. 2006's fit)", (PATIENT,), length=2, lo=0.0, hi=1.0),
    _p("patient.adaptation.slow", "double_array", (0.996, 0.004), "", "two_state: (A_s, B_s) of the slow process "
       "(Smith et al. 2006's fit)", (PATIENT,), length=2, lo=0.0, hi=1.0),
    _p("patient.spasticity.gain", "double_array", (0.0, 0.0), "N·m/rad",
       "k_r of the stretch reflex tau_s = -k_r [q - (lambda - mu dq)]+ per joint (Feldman's lambda model, Levin & Feldman 1994; 0: none)", (PATIENT,),
       length=2, lo=0.0, hi=1e4),
    _p("patient.spasticity.threshold", "double_array", (1.0, 1.0), "rad",
       "lambda: the reflex's static threshold angle per joint", (PATIENT,), length=2, lo=-100.0, hi=100.0),
    _p("patient.spasticity.velocity_gain", "double_array", (0.1, 0.1), "s",
       "mu: how fast the threshold falls with the stretch velocity, per joint", (PATIENT,), length=2, lo=0.0, hi=100.0),
    _p("patient.spasticity.delay", "double", 0.0, "s",
       "The reflex's delay: it answers the state this long ago (0: the present state)", (PATIENT,),
       lo=0.0, hi=1.0),
    _p("patient.fatigue.rate", "double", 0.0, "1/s",
       "F of the three-compartment fatigue model (3CC-r, Xia & Frey-Law 2008, Looft et al. 2018; 0: none): "
       "the voluntary torque is capped at (1 - M_F) patient.max_torque; (rate + drive) dt must stay below 1",
       (PATIENT,), lo=0.0, hi=100.0),
    _p("patient.fatigue.recovery", "double", 0.002, "1/s", "R: recovery of fatigued motor units", (PATIENT,),
       lo=0.0, hi=100.0),
    _p("patient.fatigue.rest_factor", "double", 15.0, "", "r: recovery is r R at rest (3CC-r)", (PATIENT,),
       lo=1.0, hi=1e3),
    _p("patient.fatigue.drive", "double", 10.0, "1/s", "L_D = L_R: the brain's drive to reach the target load",
       (PATIENT,), lo=0.0, hi=1e3, lo_open=True),
    _p("patient.fatigue.rest", "double", 5.0, "s", "Rest between trials (recovery at r R)", (PATIENT,),
       lo=0.0, hi=1e5),
    _p("patient.tremor.amplitude", "double_array", (0.0, 0.0), "N·m", "Tremor torque amplitude per joint (0: none)",
       (PATIENT,), length=2, lo=0.0, hi=1e3),
    _p("patient.tremor.frequency", "double", 6.0, "Hz", "Tremor frequency (pathological tremor: 4-8 Hz)", (PATIENT,),
       lo=0.0, hi=50.0),
    _p("patient.tremor.seed", "int", 0, "", "Seed of the tremor's phase per joint", (PATIENT,), lo=0, hi=2**31 - 1),
    _p("patient.triangle.slope", "double", 0.5, "N·m/s", "Slope of the Sect. 3.2 triangle, times the trial factor",
       (PATIENT,), lo=-1e4, hi=1e4),
    _p("patient.triangle.offset", "double", 0.5, "N·m", "Offset of the Sect. 3.2 triangle", (PATIENT,),
       lo=-1e4, hi=1e4),
    _p("patient.triangle.direction", "double_array", (1.0, 0.0), "", "Joint-space direction of the triangle torque",
       (PATIENT,), length=2, lo=-1e3, hi=1e3),
    _p("patient.triangle.growth", "string", "trial_plus_one", "",
       "Trial factor of the triangle: trial_plus_one (2, 3, 4, 5; reproduces the paper's means) or floor (1, 2, 3, 4)",
       (PATIENT,), choices=("trial_plus_one", "floor"), structural=True),
    _p("patient.replay.file", "string", "", "",
       "replay: an MCAP bag or a CSV file (time, two torques) whose joint torque is played at its stamps, "
       "sample-and-hold, zero outside its span", (PATIENT,)),
    _p("patient.replay.topic", "string", "patient/joint_torque", "",
       "replay: the bag topic to play (JointState effort; matched in any namespace)", (PATIENT,)),
    _p("patient.handle_force", "double_array", (0.0, 0.0), "N",
       "Constant force on the fingertip handle in the base frame (mapped to joints by J^T)", (PATIENT,),
       length=2, lo=-1e4, hi=1e4),
)

#: the parameters a therapist adjusts during a session: settable at run time on the controller, taking
#: effect at the next trial's start (``offline.simulate(changes=)`` predicts the same); the safety limits
#: are not among them: they are fixed once a node is configured
BETWEEN_TRIALS = tuple(p.name for p in PARAMS if p.between_trials)

#: the experiment's schema: what an offline run, a batch and a scenario file know (a deployment's
#: own settings extend it: :meth:`schema.Schema.extended`)
try:
    CORE = Schema(PARAMS, listing="the experiment's parameters: python -m aan_core.params; a deployment's own settings are not among them",
                  ref=(__name__, "CORE"))
except ValueError as _e:        # a law declaring a core parameter's name (or two laws one name differently)
    raise ImportError(str(_e)) from None
BY_NAME: dict[str, Param] = CORE.by_name
for_node = CORE.for_node
defaults = CORE.defaults
not_in_schema = CORE.not_in_schema


def default(name: str):
    """The default of parameter ``name`` (a :data:`PARAMS` name), for the core's dataclass fields."""
    return BY_NAME[name].default


def table(params) -> str:
    """A markdown table of ``params`` (the docs' parameter reference)."""
    def fmt(v):
        if isinstance(v, tuple):
            return "[" + ", ".join(fmt(x) for x in v) + "]"
        return str(v).lower() if isinstance(v, bool) else str(v)

    rows = ["| parameter | type | default | unit | allowed | nodes | meaning |", "|---|---|---|---|---|---|---|"]
    for p in params:
        nodes = "all" if set(p.nodes) >= set(ALL_CORE) else ", ".join(p.nodes)
        flag = "" if p.read_only else " (settable at run time)"
        allowed, meaning = p.range_text(), p.description
        if p.name == "controller.law":      # its choices are the registry's: the page lists them, a table each
            allowed, meaning = "a law's name", "The control law: a module of aan_core/laws/, each in a table below"
        rows.append(f"| `{p.name}` | {p.kind} | `{fmt(p.default)}` | {p.unit} | {allowed} | {nodes} | "
                    f"{meaning}{flag} |")
    return "\n".join(rows)


def markdown_table(laws=None) -> str:
    """The experiment's parameter reference: the table of :data:`PARAMS` but the laws' own, then one
    table per law of ``laws`` (names; default: every law of :data:`LAWS`) with its own parameters
    (``rehab_runtime.settings.markdown_table`` adds the deployment's settings: docs/parameters.md)."""
    own = {p.name for p in law_params()}
    parts = [table([p for p in PARAMS if p.name not in own])]
    for name in (LAWS if laws is None else laws):
        law = LAWS[name]
        parts += ["", f"Parameters of `controller.law: {name}` ({law.__module__}: {law.summary}):", "",
                  table(law.PARAMS) if law.PARAMS else "(none)"]
    return "\n".join(parts)


if __name__ == "__main__":
    print(markdown_table())
