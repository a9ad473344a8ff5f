"""The robot: its description read from design.json, and its actuator sizing."""
