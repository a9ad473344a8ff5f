"""Constraint sweeps: many optimizations sharing work, in parallel, resumable."""
