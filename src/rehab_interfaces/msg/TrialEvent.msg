# A trial boundary, as the node that paces the trials decides it (topic trial_event, reliable,
# transient local): the plant in lockstep, the trial manager in real time.

uint8 START = 0          # a trial starts at t0 (its first state at or after t0 is phase 0)
uint8 END = 1            # the trial reached its period: its summary follows on trial_summary
uint8 ABORT = 2          # the trial was dropped (an operator, a protective stop): the same index runs again
uint8 SESSION_END = 3    # no trial follows: the nodes finish
uint8 REFUSED = 4        # a trial manager command that could not be carried out (command, reason)
uint8 FAULT = 5          # real time: the velocity fault latched in this trial (reason says at what speed)

std_msgs/Header header   # stamp: node clock when the event was decided
uint8 kind               # one of the constants above
uint32 trial             # 1-based index of the trial (0 for SESSION_END and REFUSED)
builtin_interfaces/Time t0   # START in real time: the trial's phase 0 on the node clock; zero otherwise
float64 period           # START in real time: the trial's duration T, s; 0 otherwise
int64 tick               # lockstep: the plant's tick of the boundary; -1 in real time
string reason            # ABORT: why (empty: an operator's abort); REFUSED: why not; FAULT: the fault
string command           # the command that caused it, in words ("start 0.5 (from /trial_action 3)"): START, ABORT, SESSION_END, REFUSED
rcl_interfaces/Parameter[] changed      # START: the therapist's parameters in force from this trial on
diagnostic_msgs/KeyValue[] counters     # SESSION_END: the deciding node's counters (rehab_runtime.plain)
