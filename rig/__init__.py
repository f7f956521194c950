"""The rig application: CLI, config, building a rig (real or simulated), datasets, models, training, monitor."""
__version__ = "0.1.0"
