"""Synthetic motion data: planted chains and a model vertebral column."""
