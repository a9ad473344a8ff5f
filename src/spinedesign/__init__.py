"""spinedesign: design simple robotic spines for androids from human motion capture."""

__version__ = "0.2.0"
