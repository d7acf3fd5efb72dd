"""Bringing the AAN graph up: the composed-process executable and its node registry, sessions (domains, processes, the supervisor, the run), the demo and the graph's Fast DDS profile."""
