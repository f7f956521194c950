"""When an online monitor would first decide "slip", computed offline from the window probabilities.

Why offline: streaming inference equals the offline model on the same windows (rig.monitor.streaming, tested), so
p(slip) of the window ending at each frame is exactly what the monitor would say at that frame if it skipped
none. Scanning a trial's windows in order of their last frame gives the first slip decision without running
the rig; `rig bench monitor` measures the same thing live, with the frames a busy CPU skips.

Only windows ending inside the valid frames (the lift) count, as the reflex acts in the lift only. A dataset
built with `--lead-in seq_len-1` has a window ending at every lift frame; without a lead-in the first window ends
seq_len - 1 frames into the lift, so no decision can come earlier than that.

Delay: in camera frames from the simulator's slip onset (the `sim` truth written beside simulated trials, used
here only to measure, never to label) to the capture of the deciding frame; trials without that truth (real
data) report the decision's frame counted from the first valid frame instead.

Reference delays: beside the measured median, the median delay a detector WOULD have if it decided at lift
frame k (k = 0, 1, 2) in every slipping trial. On the simulated rig a grasp that slips starts to slip when the
lift starts (the fingers accelerate, the object stays), so the lift frame of a decision says how much slip it
could have seen; these medians are the floor a delay figure must be read against, the way a backbone time is
read against the machine's arithmetic floor (docs/BENCHMARKS.md, issue 17).
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

from protocols.trial_files import SLIP, STABLE, read_trial

FPS = 30.0
REFERENCE_LIFT_FRAMES = (0, 1, 2)     # the lift frames of the reference delays (module docstring)


def first_decision(ends: list[int], p_slip: list[float], first_valid: int, threshold: float,
                   confirm: int = 1) -> int | None:
    """The end frame of the window that completes `confirm` consecutive frames with p(slip) >= threshold,
    among windows ending at or after `first_valid` (ends ascending and stride 1), or None."""
    run, prev = 0, None
    for end, p in zip(ends, p_slip):
        if end < first_valid:
            continue
        if prev is not None and end != prev + 1:
            run = 0                          # a gap in the windows breaks the consecutive count
        run = run + 1 if p >= threshold else 0
        prev = end
        if run >= confirm:
            return end
    return None


def onset_frame_delay(trial, decision_frame: int) -> float | None:
    """Frames from the simulator's slip onset to the capture of `decision_frame`, or None without sim truth."""
    grasp = ((trial.meta.get("sim") or {}).get("grasp") or {})
    onset = grasp.get("slip_onset_t")
    if onset is None:
        return None
    times = [float(r["t"]) for r in trial.frames]
    return (times[decision_frame] - float(onset)) * FPS


def lift_frame_at(trial, t: float) -> int | None:
    """The lift frame (counted from the first valid frame) of the last valid frame captured at or before time
    t: where a live decision at t sits against the reference delays. None before the lift. Times within 0.1 ms
    count as the same instant (frames.csv rounds capture times; frames are 33 ms apart)."""
    first, last = trial.valid_frames
    times = [float(r["t"]) for r in trial.frames[first:last + 1]]
    at = sum(1 for x in times if x <= float(t) + 1e-4)
    return at - 1 if at else None


def decision_timing(data_dir, trial_rows: list[dict], window_trials: list[str], window_starts: list[int],
                    p_slip: list[float], seq_len: int, threshold: float = 0.5, confirm: int = 1,
                    trial_cache: dict | None = None) -> dict:
    """Per-trial first slip decisions of a split and their summary (module docstring).

    trial_rows: the dataset manifest's rows of the split; window_*: one entry per window (its trial path and
    start frame) with its p(slip). trial_cache: a dict that keeps the trials read for their onset across calls
    (a sweep over rules reads each trial once)."""
    cache = {} if trial_cache is None else trial_cache

    def trial(rel):
        if rel not in cache:
            cache[rel] = read_trial(Path(data_dir) / rel)
        return cache[rel]

    by_trial = defaultdict(list)
    for rel, start, p in zip(window_trials, window_starts, p_slip):
        by_trial[rel].append((int(start) + seq_len - 1, float(p)))
    per_trial, delays, lift_frames = [], [], []
    reference = {k: [] for k in REFERENCE_LIFT_FRAMES}
    stable_windows = stable_false_windows = 0
    for row in trial_rows:
        wins = sorted(by_trial.get(row["path"], []))
        if not wins:
            continue
        first_valid = int(row["valid_frames"][0])
        ends = [e for e, _ in wins]
        ps = [p for _, p in wins]
        frame = first_decision(ends, ps, first_valid, threshold, confirm)
        entry = {"trial": row["path"], "label": int(row["label"]), "first_window_end": ends[0] - first_valid,
                 "decision_frame": frame, "decision_lift_frame": None if frame is None else frame - first_valid,
                 "delay_from_onset_frames": None}
        if row["label"] == STABLE:
            in_lift = [p for e, p in wins if e >= first_valid]
            stable_windows += len(in_lift)
            stable_false_windows += sum(p >= threshold for p in in_lift)
        else:
            for k in REFERENCE_LIFT_FRAMES:
                if first_valid + k < len(trial(row["path"]).frames):
                    d = onset_frame_delay(trial(row["path"]), first_valid + k)
                    if d is not None:
                        reference[k].append(d)
        if row["label"] != STABLE and frame is not None:
            entry["delay_from_onset_frames"] = onset_frame_delay(trial(row["path"]), frame)
            lift_frames.append(frame - first_valid)
            if entry["delay_from_onset_frames"] is not None:
                delays.append(entry["delay_from_onset_frames"])
        per_trial.append(entry)
    slipping = [e for e in per_trial if e["label"] == SLIP]
    stable = [e for e in per_trial if e["label"] == STABLE]
    return {
        "threshold": threshold, "confirm": confirm,
        "slip_trials": len(slipping), "missed_slips": sum(e["decision_frame"] is None for e in slipping),
        "median_delay_from_onset_frames": _median(delays), "delays_from_onset_frames": delays,
        "median_decision_lift_frame": _median(lift_frames),
        "median_delay_if_decided_at_lift_frame": {k: _median(v) for k, v in reference.items()},
        "stable_trials": len(stable), "false_slip_trials": sum(e["decision_frame"] is not None for e in stable),
        "false_slip_window_rate": (stable_false_windows / stable_windows) if stable_windows else None,
        "earliest_window_lift_frame": min((e["first_window_end"] for e in per_trial), default=None),
        "trials": per_trial,
    }


# The rules `choose_rule` considers: every threshold with every confirmation count.
RULE_THRESHOLDS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.97, 0.99)
RULE_CONFIRMS = (1, 2, 3)
TARGET_MEDIAN_DELAY = 1.0       # frames after the slip onset (issue 17's reflex target)


def _logit(p: float) -> float:
    p = min(max(float(p), 1e-6), 1 - 1e-6)
    return math.log(p / (1 - p))


def confirmed_peak(ends: list[int], p_slip: list[float], first_valid: int, confirm: int) -> float:
    """The highest level that `confirm` consecutive lift windows all reach: a rule (threshold, confirm) decides
    "slip" in the trial exactly when its threshold is at or below this."""
    lift = [(e, p) for e, p in zip(ends, p_slip) if e >= first_valid]
    best = 0.0
    for i in range(len(lift) - confirm + 1):
        run = lift[i:i + confirm]
        if run[-1][0] - run[0][0] == confirm - 1:              # consecutive frames only
            best = max(best, min(p for _, p in run))
    return best


def choose_rule(data_dir, trial_rows: list[dict], window_trials: list[str], window_starts: list[int],
                p_slip: list[float], seq_len: int, target_delay: float = TARGET_MEDIAN_DELAY,
                thresholds=RULE_THRESHOLDS, confirms=RULE_CONFIRMS) -> dict:
    """The decision rule (threshold, confirm) for a run, chosen on these trials (the VALIDATION split's).

    Why a margin: on a few validation objects every rule may already be free of false decisions, so their
    count cannot tell the rules apart; how far the stable trials stay below the threshold can. Among the rules
    that miss no slipping trial, decide none of the stable ones and keep the median delay within `target_delay`
    frames, the one with the widest stable margin wins: the smallest, over stable trials, of logit(threshold) -
    logit(the trial's confirmed peak p(slip)) (ties: the shorter delay). That is the most cautious rule the
    delay target allows, the cover an unseen object's unfamiliar look needs. When no rule meets the target, the
    fewest missed + false trials, then the shortest delay, win, and "met" says False.
    Returns {"threshold", "confirm", "rule", "met", "margin_logit", "validation": timing summary, "candidates"}."""
    by_trial = defaultdict(list)
    for rel, start, p in zip(window_trials, window_starts, p_slip):
        by_trial[rel].append((int(start) + seq_len - 1, float(p)))
    stable_rows = [r for r in trial_rows if int(r["label"]) == STABLE and by_trial.get(r["path"])]
    cache: dict = {}
    candidates = []
    for confirm in confirms:
        peaks = []
        for r in stable_rows:
            wins = sorted(by_trial[r["path"]])
            peaks.append(confirmed_peak([e for e, _ in wins], [p for _, p in wins], int(r["valid_frames"][0]),
                                        confirm))
        for threshold in thresholds:
            t = decision_timing(data_dir, trial_rows, window_trials, window_starts, p_slip, seq_len, threshold,
                                confirm, trial_cache=cache)
            delay = t["median_delay_from_onset_frames"]
            margin = min((_logit(threshold) - _logit(pk) for pk in peaks), default=math.inf)
            met = (t["missed_slips"] == 0 and t["false_slip_trials"] == 0 and delay is not None
                   and delay <= target_delay)
            candidates.append({"threshold": threshold, "confirm": confirm, "met": met, "margin_logit": margin,
                               "missed_slips": t["missed_slips"], "false_slip_trials": t["false_slip_trials"],
                               "median_delay_from_onset_frames": delay})
    inf = math.inf
    met = [c for c in candidates if c["met"]]
    if met:
        best = max(met, key=lambda c: (c["margin_logit"], -c["median_delay_from_onset_frames"]))
    else:
        best = min(candidates, key=lambda c: (c["missed_slips"] + c["false_slip_trials"],
                                              inf if c["median_delay_from_onset_frames"] is None
                                              else c["median_delay_from_onset_frames"]))
    summary = decision_timing(data_dir, trial_rows, window_trials, window_starts, p_slip, seq_len,
                              best["threshold"], best["confirm"], trial_cache=cache)
    summary.pop("trials")
    rule = (f"widest stable margin on validation with 0 missed, 0 false, median delay <= {target_delay:g} frames"
            if met else "fewest missed + false validation trials, then the shortest delay (target not met)")
    for c in candidates:                      # JSON has no infinity (no stable trials: no margin to speak of)
        c["margin_logit"] = None if math.isinf(c["margin_logit"]) else round(c["margin_logit"], 4)
    return {"threshold": best["threshold"], "confirm": best["confirm"], "rule": rule, "met": bool(met),
            "margin_logit": best["margin_logit"], "validation": summary, "candidates": candidates}


def _median(values: list[float]) -> float | None:
    if not values:
        return None
    s = sorted(values)
    mid = len(s) // 2
    return float(s[mid]) if len(s) % 2 else float((s[mid - 1] + s[mid]) / 2)


def format_timing(t: dict) -> str:
    """One line for `rig evaluate`."""
    def fmt(v, spec=".1f"):
        return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else format(v, spec)
    rate = t["false_slip_window_rate"]
    return (f"first slip decision (p>={t['threshold']:g} x{t['confirm']}, lift windows only): "
            f"{t['slip_trials'] - t['missed_slips']}/{t['slip_trials']} slipping trials decided, median "
            f"{fmt(t['median_delay_from_onset_frames'])} frames after the simulator's slip onset (lift frame "
            f"{fmt(t['median_decision_lift_frame'])}); false decisions on {t['false_slip_trials']}/"
            f"{t['stable_trials']} stable trials ({fmt(None if rate is None else 100 * rate, '.2f')} % of their "
            f"lift windows); earliest window ends at lift frame {t['earliest_window_lift_frame']}"
            + _reference_text(t.get("median_delay_if_decided_at_lift_frame") or {}, fmt))


def _reference_text(reference: dict, fmt) -> str:
    known = {int(k): v for k, v in reference.items() if v is not None}
    if not known:
        return ""
    return ("; a decision at lift frame " + "/".join(str(k) for k in known) + " in every slipping trial would be "
            + "/".join(fmt(v, ".2f") for v in known.values()) + " frames after the onset")
