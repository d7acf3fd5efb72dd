"""ROS-free core of the iterative assist-as-needed controller with interaction factor.

Cao, Cheng, Yang et al., Sci China Tech Sci 64:836-846 (2021). Imports no rclpy: the nodes, the
offline runner and the tests share these equations.
"""
