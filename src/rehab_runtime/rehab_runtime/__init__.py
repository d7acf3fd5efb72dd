"""The runtime every node of the AAN graph needs and nothing more: the node base, message conversion
and validation (stamps onto the core's tick grid), topics and QoS, parameters declared from the graph's schema (the core's experiment and the graph's settings),
the Jazzy main() runner, the teardown turn and the machine's domain lock."""
