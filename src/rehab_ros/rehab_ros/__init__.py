"""ROS 2 glue shared by the AAN nodes: parameters from the core schema, message conversion, lockstep gating, multi-node processes, MCAP recorder, sessions and bag tools."""
