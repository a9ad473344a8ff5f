"""Outputs: the fit's tables and plots, the spec sheet, the robot models, animations."""
