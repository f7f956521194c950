"""Importers: turn other people's grasp datasets into our trial format (protocols.trial_files), one module each."""
