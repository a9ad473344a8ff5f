"""Design mode: the geometry fitted to the whole trajectory with the robot's constraints."""
