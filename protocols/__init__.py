"""Acquisition protocols: the grasp-lift routine, calibration, recording, trial files, label evidence. Uses only the device interfaces of drivers/."""
