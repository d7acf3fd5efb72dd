# The real-time trial manager's state, published every 0.1 s (topic trial_status).

uint8 IDLE = 0           # no trial runs; the next starts on a command (or automatically)
uint8 RUNNING = 1
uint8 ENDED = 2          # the session ended

std_msgs/Header header   # stamp: node clock
uint8 state              # one of the constants above
uint32 trial             # the running (or next) trial, 1-based
uint32 trials_done       # trials that reached their period
float64 phase            # s from the trial's t0 to the latest state's stamp (NaN unless RUNNING with a state)
float64 elapsed          # s from t0 on the node clock (NaN unless RUNNING)
float64 period           # the running (or next) trial's T, s
float64[2] error         # the latest q - q_d, rad (NaN unless RUNNING with a state)
uint64 commands          # torque commands sent so far
float64[4] stiffness     # K of the running trial's latest command, N·m/rad, row-major 2x2 (NaN unless RUNNING with a command)
