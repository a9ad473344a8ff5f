"""The modes: how a chain's geometry is fitted and its structure searched."""
