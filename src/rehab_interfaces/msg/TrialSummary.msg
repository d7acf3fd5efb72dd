# One trial's results, from the controller's own inputs (topic trial_summary). Vectors are per joint;
# 2x2 matrices row-major. A value the trial did not measure is NaN (never 0); has_w is false for a law
# without an interaction factor.

std_msgs/Header header          # stamp: node clock when the trial closed
uint32 index                    # 1-based trial index
string law                      # controller.law it ran with
float64 period                  # its duration T, s
bool has_w
float64 w                       # interaction factor w_i (NaN unless has_w)
float64[2] tracking_error       # q_e(T) = q(T) - q_d(T), rad
float64[2] final_position       # q(T), rad
float64[2] mean_interaction_torque   # mean of the measured tau_i, N·m (NaN: not measured)
float64[2] mean_estimated_torque     # mean of the observer's estimate, N·m (NaN: not used)
float64[4] mean_stiffness       # mean K over the trial, N·m/rad
float64[4] final_stiffness      # K(T), N·m/rad
float64 cost                    # V = V_p + V_c (eq. 4)
float64 cost_p                  # V_p: kinetic term at T
float64 cost_c                  # V_c: the stiffness cost integral
float64 max_abs_torque          # largest |tau_c| commanded, N·m
uint32 stiffness_limited_ticks  # commands whose K the stiffness limit scaled
bool velocity_fault             # the velocity fault latched (the numbers then measure the hold)
float64 rms_error               # RMS of ||q - q_d||, rad
float64 robot_work              # positive work of the robot, J
float64 rms_robot_torque        # RMS of ||tau_c||, N·m
float64 patient_effort          # RMS of ||tau_i||, N·m
float64 participation           # patient's share of the torque, 1
float64 work_share              # patient's share of the positive work, 1
float64 sparc                   # smoothness of the end-point speed over the movement (SPARC), 1
float64 observer_error          # RMS of ||tau_hat - tau_i||, N·m (NaN: no estimate seen)
