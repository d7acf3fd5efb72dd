"""Patient emulator node: publishes the interaction torques of the scenario's profile."""
