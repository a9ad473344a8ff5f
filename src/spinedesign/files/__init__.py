"""Files: atomic writes, output transactions, safe names, bounded reads."""
