"""The study: the problem file, the spine markers, the sagittal plane, the reference posture."""
