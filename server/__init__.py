"""blendagger server: the arbitration core, the wire protocol, the episode format, and the
teleoperation service. Importing this package imports neither torch nor FastAPI."""

__version__ = "0.1.0"
