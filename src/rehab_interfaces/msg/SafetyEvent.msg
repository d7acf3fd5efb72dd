# A protective stop engaged or released, or standstill reached (topic safety_event, reliable,
# transient local).

uint8 PROTECTIVE_STOP = 0
uint8 STANDSTILL = 1
uint8 RESET = 2

std_msgs/Header header   # stamp: node clock of the event
string node              # the node that says it (fully qualified)
uint8 kind               # one of the constants above
string reason            # PROTECTIVE_STOP: why it engaged; RESET: the reason it had held for
float64[2] pose          # PROTECTIVE_STOP: the pose held, rad (NaN otherwise)
float64[2] q             # the joint angles at the event, rad (NaN for RESET)
float64[2] dq            # PROTECTIVE_STOP: the joint velocities at engagement, rad/s (NaN otherwise)
float64 after            # STANDSTILL: s from engagement to standstill (NaN otherwise)
