# A command to the real-time trial manager (topic trial_manager/command, reliable, volatile): what
# cannot be carried out is refused on trial_event (kind REFUSED, naming the command and why).

uint8 START = 0          # start the next trial now
uint8 ABORT = 1          # abort the running trial: its index runs again on the next start
uint8 END = 2            # end the session (a running trial is aborted first)

std_msgs/Header header
uint8 command            # one of the constants above
float64 period           # START: the trial's T, s (0: trial_manager.period, or else trial_period)
string client            # who asks (a node's name, a UI's): said back in a refusal
