"""Paper mode: links copied from the reference posture, angles fitted per frame."""
