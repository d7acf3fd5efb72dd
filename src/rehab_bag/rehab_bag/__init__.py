"""Recording and reading the graph's traffic: rosbag2-shaped MCAP writing, reading and recovery (no
rclpy), the bag_recorder node, the bag tools (info, report, export, recover) and the check of a bag
against what the graph published."""
