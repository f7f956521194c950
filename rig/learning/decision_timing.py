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
"""
from __future__ import annotations

import math
from collections import defaultdict
from pathlib import Path

from protocols.trial_files import SLIP, STABLE, read_trial

FPS = 30.0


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


def decision_timing(data_dir, trial_rows: list[dict], window_trials: list[str], window_starts: list[int],
                    p_slip: list[float], seq_len: int, threshold: float = 0.5, confirm: int = 1) -> dict:
    """Per-trial first slip decisions of a split and their summary (module docstring).

    trial_rows: the dataset manifest's rows of the split; window_*: one entry per window (its trial path and
    start frame) with its p(slip)."""
    by_trial = defaultdict(list)
    for rel, start, p in zip(window_trials, window_starts, p_slip):
        by_trial[rel].append((int(start) + seq_len - 1, float(p)))
    per_trial, delays, lift_frames = [], [], []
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
        elif frame is not None:
            entry["delay_from_onset_frames"] = onset_frame_delay(read_trial(Path(data_dir) / row["path"]), frame)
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
        "stable_trials": len(stable), "false_slip_trials": sum(e["decision_frame"] is not None for e in stable),
        "false_slip_window_rate": (stable_false_windows / stable_windows) if stable_windows else None,
        "earliest_window_lift_frame": min((e["first_window_end"] for e in per_trial), default=None),
        "trials": per_trial,
    }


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
            f"lift windows); earliest window ends at lift frame {t['earliest_window_lift_frame']}")
