"""The library version, in a module of its own so that any part can read it without
importing the agents."""

__version__ = "0.1.0"
