"""The reward oracle: highway-env observations → the action a careful driver would take."""

__version__ = "0.1.0"
