"""Recordings: the readers of every motion-capture format, and the trial they make."""
