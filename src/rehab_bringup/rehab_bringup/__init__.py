"""Bringing the AAN graph up: the composed-process executable and its node registry, sessions
(processes, the supervisor node, the run), the demo and the graph's Fast DDS profile."""
