"""trackenv: 3D multi-object cooperative tracking as a sequential-decision environment."""

__version__ = "0.1.0"
