"""Exports: our trials as the formats other tools read (LeRobot datasets, MCAP robot logs for Foxglove).

Every export is derived from the trial files, read through `protocols.trial_files`, repeatable, and never
writes into a trial folder; the trial format stays the source of truth.
"""
