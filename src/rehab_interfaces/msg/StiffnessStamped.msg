# The stiffness K(t) a command ran with, stamped with the state it answers (topic stiffness).

std_msgs/Header header   # stamp: the state's (so K(t) lines up with q(t) by stamp, not by order)
float64[4] k             # K, N·m/rad, row-major 2x2 symmetric positive semi-definite
