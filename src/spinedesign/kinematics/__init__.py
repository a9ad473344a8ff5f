"""Kinematics: the planar serial chain, stated once, and its per-frame angle fit."""
