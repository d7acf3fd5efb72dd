"""The graph's own settings: how the experiment is deployed, not what it is (the ROS-free core's
schema, :mod:`aan_core.params`, holds the experiment's parameters and knows none of these).

:data:`RUNTIME`: the graph's mode, input QoS, trial manager, lifecycle, the watchdogs, who must be
subscribed before the robot starts; :data:`SCHEMA` is the core's schema extended with them, the one
the nodes declare from (:mod:`rosparams`) and a session loads a scenario with (:func:`load`).
:data:`RECORDER_PARAMS` and :data:`VIEW_PARAMS` are the bag recorder's and the live view's own.
``python -m rehab_runtime.settings`` prints docs/parameters.md's tables.
"""
from __future__ import annotations

from aan_core import params as P
from aan_core import scenario
from aan_core.schema import ALL_CORE, CONTROLLER, OBSERVER, PATIENT, ROBOT_SIM, Param
from aan_core.schema import param as _p

#: the names of the graph's two nodes beyond the experiment's four
RECORDER, VIEW = "bag_recorder", "live_view"
_ALL = ALL_CORE

RUNTIME: tuple[Param, ...] = (
    _p("graph.mode", "string", "lockstep", "",
       "lockstep: the plant steps when every input of the step has arrived (deterministic, equal to offline); "
       "realtime: the deployment mode: time by the node clock (phase = time since the trial started), trials "
       "started and ended by the trial manager, the latest inputs used", _ALL,
       choices=("lockstep", "realtime"), scenario=False),
    _p("inputs.reliability", "string", "best_effort", "",
       "Real time: reliability of the subscriptions to the robot's topics (volatile, depth 10); best_effort "
       "matches both reliable and best-effort (sensor-data) publishers", _ALL,
       choices=("best_effort", "reliable"), scenario=False),
    _p("interaction_factor.measured_source", "string", "joint_torque", "",
       "The sensor behind a measured interaction torque: joint_torque (JointState effort on interaction_torque) "
       "or handle_wrench (the handle F/T sensor's WrenchStamped, force in the base frame, mapped by J^T(q); "
       "real time only)", (CONTROLLER,), choices=("joint_torque", "handle_wrench"), scenario=False),
    _p("command.shape", "string", "joint_state", "",
       "Torque command shape: joint_state (JointState effort on torque_command) or float64_multi_array "
       "(std_msgs/Float64MultiArray on commands, in joint_names order: a ros2_control JointGroupEffortController; "
       "real time only)", (ROBOT_SIM, CONTROLLER), choices=("joint_state", "float64_multi_array"), scenario=False),
    _p("trial_manager.auto", "bool", True, "",
       "Real time: the controller runs the scenario's trials back to back and then ends the session; false: "
       "trials start on the start_trial service and the session ends on end_session only", (CONTROLLER,),
       scenario=False),
    _p("trial_manager.rest", "double", 0.2, "s",
       "Real time, auto: time between the end of a trial and the start of the next (the robot's return to the "
       "start pose)", (CONTROLLER,), lo=0.0, hi=3600.0, scenario=False),
    _p("trial_manager.lead", "double", 0.02, "s",
       "Real time: a trial starts this long after it is started (trial_event start carries the instant, t0_ns), "
       "so that the robot can return to its start pose exactly then (our plant resets at its first step from t0)",
       (CONTROLLER,), lo=0.0, hi=10.0, scenario=False),
    _p("trial_manager.period", "double", 0.0, "s",
       "Real time: duration of the trials started from now on; 0 uses trial_period (takes effect at the next "
       "trial start)", (CONTROLLER,), lo=0.0, hi=1e5, scenario=False, read_only=False),
    _p("graph.autostart", "bool", True, "",
       "The node configures and activates itself when it starts; false: it waits, unconfigured, for a lifecycle "
       "manager (./rehab session, or the lifecycle_msgs services ~/change_state)", _ALL, scenario=False),
    _p("graph.max_missed_fraction", "double", 0.01, "",
       "Real time: a session whose plant missed more than this fraction of its trials' deadlines fails (as one "
       "with a stale step or a protective stop does), its figures in the verdict", (ROBOT_SIM,),
       lo=0.0, hi=1.0, scenario=False),
    _p("graph.extra_publishers", "int", 0, "",
       "Publishers beyond the graph's own that may reach one of a node's inputs (inside the graph's partition: their "
       "messages count, and no message says whose it is) before the node fails naming them; 0 in a deployment, "
       "1 for a test harness that injects inputs (README: trust on the graph)", _ALL, lo=0, hi=100, scenario=False),
    _p("graph.state_subscribers", "int", 1, "",
       "The plant starts once joint_states has this many subscriptions (observer, controller, patient, "
       "recorder: a session sets it)", (ROBOT_SIM,), lo=0, hi=1000, scenario=False),
    _p("graph.observers", "int", 0, "",
       "Passive subscribers outside the graph (session supervisor, recorder) that must see trial_event and "
       "trial_summary: the plant starts only once they subscribe, and every node lingers at the end until "
       "they have acknowledged its messages (a session sets it)", _ALL, lo=0, hi=100, scenario=False),
    _p("graph.recorders", "int", 0, "",
       "Recorders that must be subscribed to /clock (volatile: no history to catch up from) before the "
       "plant starts (a session sets it)", (ROBOT_SIM,), lo=0, hi=100, scenario=False),
    _p("graph.linger", "double", 5.0, "s",
       "Longest wall time a node waits after the session for its messages to be acknowledged", _ALL,
       lo=0.0, hi=600.0, scenario=False),
    _p("graph.start_delay", "double", 0.0, "s",
       "Wall time the plant waits after every input has a publisher before the first step", (ROBOT_SIM,),
       lo=0.0, hi=60.0, scenario=False),
    # -- the watchdogs: one group, one meaning per value (each names who acts on it and how) --------
    _p("watchdog.input_timeout", "double", 10.0, "s",
       "Wall time an input a node waits for may make no progress before the node fails naming it, in either "
       "mode: the plant waits this long, the other nodes twice as long (in lockstep the plant misses a step's "
       "input first and names it; in real time a robot that stops publishing fails the observer, controller "
       "and patient, after the controller's protective stop of watchdog.state_timeout)", _ALL,
       lo=0.0, hi=3600.0, lo_open=True, scenario=False),
    _p("watchdog.command_timeout", "double", 0.02, "s",
       "Real time: no new torque command for this long (in the plant's own steps, and in time) is stale, and the plant "
       "latches its protective stop", (ROBOT_SIM,),
       lo=0.0, hi=60.0, lo_open=True, scenario=False),
    _p("watchdog.patient_timeout", "double", 0.2, "s",
       "Real time: no patient input for this long in a trial, once they flowed (in the plant's own steps, and in "
       "time), is the emulated patient lost: the plant latches its protective stop (a live emulator was seen "
       "silent for 109 ms on a loaded machine)", (ROBOT_SIM,),
       lo=0.0, hi=60.0, lo_open=True, scenario=False),
    _p("watchdog.state_timeout", "double", 0.05, "s",
       "Real time: the controller latches its protective stop (and an automatic session fails) when no state, or "
       "no estimate the law uses, has arrived for this long once they flowed; the robot's own check is "
       "watchdog.command_timeout", (CONTROLLER,), lo=0.0, hi=3600.0, lo_open=True, scenario=False),
    _p("watchdog.max_age", "double", 0.05, "s",
       "Real time: a state (or sensor reading) stamped more than this before the node clock's now is rejected "
       "and counted", (OBSERVER, CONTROLLER, PATIENT), lo=0.0, hi=60.0, lo_open=True, scenario=False),
    _p("watchdog.max_lead", "double", 0.005, "s",
       "Real time: a state stamped more than this after the node clock's now (from the future) is rejected "
       "and counted", (OBSERVER, CONTROLLER, PATIENT), lo=0.0, hi=60.0, scenario=False),
)

#: names the graph's settings no longer have, and the setting that took each one's meaning: given,
#: they are refused naming the new one (a setting must not be ignored silently, the node then running
#: a default)
RENAMED = {"graph.input_timeout": "watchdog.input_timeout", "graph.command_timeout": "watchdog.command_timeout",
           "graph.patient_timeout": "watchdog.patient_timeout", "inputs.stale_after": "watchdog.state_timeout",
           "inputs.max_age": "watchdog.max_age", "inputs.max_lead": "watchdog.max_lead"}

#: the experiment's parameters and the graph's settings: what a graph node declares, a session loads
SCHEMA = P.CORE.extended(RUNTIME, RENAMED, listing="python -m rehab_runtime.settings lists them all",
                         ref=(__name__, "SCHEMA"))
BY_NAME = SCHEMA.by_name


def load(name_or_path, overrides: dict | None = None) -> scenario.Scenario:
    """:func:`aan_core.scenario.load` with the graph's settings known (a session's ``--set graph.mode=...``)."""
    return scenario.load(name_or_path, overrides, schema=SCHEMA)


def build(name: str, given: dict) -> scenario.Scenario:
    """:func:`aan_core.scenario.build` with the graph's settings known (a bag's stored scenario)."""
    return scenario.build(name, given, schema=SCHEMA)


_REC = (RECORDER,)

#: The bag recorder's own parameters (its node's alone: not in :data:`SCHEMA`).
RECORDER_PARAMS: tuple[Param, ...] = (
    _p("output", "string", "", "",
       "Path of the .mcap file to write (required; must not exist yet, or be empty: a reserved name; parent "
       "directories are created)", _REC,
       scenario=False),
    _p("compression", "string", "none", "", "Chunk compression (none is rosbag2's default)", _REC,
       choices=("none", "zstd", "lz4"), scenario=False),
    _p("chunk_size", "int", 786432, "bytes", "A chunk is closed once its uncompressed content exceeds this", _REC,
       lo=1024, hi=1073741824, scenario=False),
    _p("max_chunk_interval", "double", 1.0, "s",
       "A chunk is also closed (and written to the OS) once it is this old, so a killed recorder loses at most "
       "about this much; 0: by size only", _REC, lo=0.0, hi=3600.0, scenario=False),
    _p("discovery_period", "double", 0.2, "s", "Period of the poll for new topics and publishers", _REC,
       lo=0.01, hi=60.0, scenario=False),
    _p("all_namespaces", "bool", False, "",
       "Also record the topics discovered outside the recorder's own namespace (another robot's graph); by default "
       "a recorder in /finger1 records /finger1/... only (in the root namespace: everything)", _REC, scenario=False),
    _p("scenario_name", "string", "", "", "Name of the scenario stored with its parameters (e.g. paper-3.1a)", _REC,
       scenario=False),
    _p("robots_file", "string", "", "",
       "A YAML file {namespace: {scenario_name, parameters}} of several robots recorded into one bag (./rehab session "
       "--robot writes it): each robot's scenario is stored as its own rehab_scenario/<namespace> record", _REC,
       scenario=False),
    _p("source_timestamps", "bool", False, "",
       "publish_time from the publisher's source timestamp (rmw message info) instead of the receive time; "
       "needs the SingleThreadedExecutor (several times slower than the EventsExecutor)", _REC, scenario=False),
)


_VIEW = (VIEW,)
VIEW_PARAMS: tuple[Param, ...] = (
    _p("host", "string", "127.0.0.1", "", "Address the Foxglove WebSocket server listens on (0.0.0.0: every interface)",
       _VIEW, scenario=False),
    _p("port", "int", 8765, "", "Its TCP port (0: any free one, named in the node's log)", _VIEW, lo=0, hi=65535,
       scenario=False),
    _p("max_rate", "double", 100.0, "Hz", "Messages per second per topic sent to viewers at most (the rest dropped "
       "for them, never held); 0: every message", _VIEW, lo=0.0, hi=100000.0, scenario=False),
    _p("discovery_period", "double", 0.2, "s", "Period of the poll for new topics", _VIEW, lo=0.01, hi=60.0,
       scenario=False),
    _p("all_namespaces", "bool", False, "", "Also serve the topics outside the view's own namespace (another robot's)",
       _VIEW, scenario=False),
    _p("client_publish", "bool", False, "", "Let Foxglove clients publish to the operator topics of the view's "
       "namespace (e_stop, safety_reset, trial_manager/command) and to nothing else", _VIEW, scenario=False),
    _p("publish_namespaces", "string_array", (".",), "", "With client_publish: the namespaces whose operator topics "
       "clients may publish to ('.': the view's own; a relative name is under it), e.g. [/finger1, /finger2] for a "
       "view of several robots", _VIEW, scenario=False),
)


def markdown_table(laws=None) -> str:
    """docs/parameters.md's tables (a test keeps them equal): the experiment's
    (:func:`aan_core.params.markdown_table`), then the graph's settings, the recorder's, the live view's."""
    return "\n".join([P.markdown_table(laws), "", "Graph settings (the deployment's, not the experiment's):", "",
                      P.table(RUNTIME), "", "Recorder (bag_recorder) parameters:", "", P.table(RECORDER_PARAMS), "",
                      "Live view (live_view) parameters:", "", P.table(VIEW_PARAMS)])


if __name__ == "__main__":
    print(markdown_table())
