"""Benchmarks of the AAN graph: the bare rclpy ring of the graph's shape (ring_bench), graph against
ring in every layout, the Python per tick of each callback, and the DDS teardown hang count."""
