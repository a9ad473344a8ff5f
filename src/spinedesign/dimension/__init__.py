"""From a chosen structure to the dimensions of a spine, and its design.json record."""
