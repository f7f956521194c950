"""Learning: trial files -> dataset manifest (datasets) -> feature cache (features) -> training (train) ->
metrics and decision timing (evaluate, decision_timing, plots) and whole experiments (experiment, on the
public Li et al. 2018 data too). Reads trials only through protocols.trial_files; never touches a device."""
