"""tagrl: multi-UAV target search with MAPPO and temporally asynchronous grouped environments."""

__version__ = "0.1.0"
