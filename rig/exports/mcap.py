"""`rig export mcap`: a trial (or every trial of a DATA folder) as an MCAP robot log that Foxglove opens.

The messages are the ones the live view serves (rig.exports.foxglove_messages, whose docstring lists the
topics): the camera JPEGs as they are, the tactile maps and the full reading per frame, gripper, z and phase,
the live monitor's p(slip) and decision where the trial has a monitor.csv, and the native-rate tactile
readings. Every log time is the capture time on the rig clock. Each trial also gets a `/trial` message at
its first frame and an MCAP metadata record ("trial ...") with its object, labels, widths and source path.

The file is written through foxglove-sdk into a hidden file beside FILE and renamed at the end, so a failed or
interrupted export leaves nothing behind; it never writes into DATA.
"""
from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import foxglove
from tqdm import tqdm

from protocols.trial_files import Trial, list_trials, read_trial
from rig.errors import UserError
from rig.exports.foxglove_messages import (ChannelSet, FrameRow, frame_messages, monitor_message,
                                           tactile_native_message, trial_message)


@dataclass
class McapSummary:
    out: Path
    trials: int = 0
    frames: int = 0
    messages: int = 0
    seconds: float = 0.0
    overlapping: list[str] = field(default_factory=list)


def trials_of(source: Path, include_calibration: bool = False) -> list[Trial]:
    """A trial folder -> [it]; an object folder (DATA/<object>) -> its trials; a DATA folder -> all of them."""
    if (source / "meta.json").exists() or source.name.endswith(".partial"):
        return [read_trial(source)]
    if not source.is_dir():
        raise UserError(f"{source}: no such trial or data folder; pass DATA/<object>/trial_NNN or DATA")
    if any((d / "meta.json").exists() for d in source.glob("trial_*")):
        trials = list_trials(source.parent, objects=[source.name], include_calibration=include_calibration)
    else:
        trials = list_trials(source, include_calibration=include_calibration)
    if not trials:
        raise UserError(f"{source}: no completed trials (a trial folder holds meta.json); record some with rig collect")
    return trials


def trial_info(trial: Trial) -> dict[str, str]:
    m = trial.meta
    return {"object": trial.object, "trial": str(m.get("trial", trial.path.name)), "label": str(trial.label),
            "evidence_label": str(trial.evidence_label), "commanded_width_mm": str(m.get("commanded_width_mm", "")),
            "critical_width_mm": str(m.get("critical_width_mm", "")), "flags": ",".join(m.get("flags") or []),
            "source_path": str(trial.path.resolve())}


def trial_messages(trial: Trial):
    """Every message of one trial, frame by frame (memory: one frame's image at a time)."""
    rows = trial.frames
    if not rows:
        return
    array = trial.tactile_kind == "array"
    tactile = trial.tactile() if array else None
    baseline = trial.tactile_baseline() if array and "tactile_baseline" in trial.meta else None
    yield trial_message(trial_info(trial), rows[0]["t"])
    for i, r in enumerate(rows):
        ages = tuple(r.get(f"tactile_age_ms_{s}", float("nan")) for s in range(tactile.shape[1])) if array else ()
        yield from frame_messages(FrameRow(
            frame=i, t_capture=r["t"], jpeg=trial.image_path(i).read_bytes(), gripper_mm=r["gripper_mm"],
            z_mm=r["z_mm"], phase=r["phase"], tactile=tactile[i] if array else None, tactile_age_ms=ages,
            baseline=baseline,
            tactile_jpeg=None if array else trial.tactile_image_path(i).read_bytes()))
    for rec in trial.monitor_records() or []:
        if rec.get("frame") is None or rec.get("t_capture") is None:
            continue
        yield monitor_message(rec["frame"], rec["t_capture"], rec.get("p_slip"), rec.get("slip"),
                              rec.get("latency_ms"), rec.get("t_decision"))
    if array and (trial.path / "tactile_raw.npz").exists():
        raw = trial.tactile_raw()
        for t, s, q, xyz in zip(raw["t"], raw["sensor"], raw["seq"], raw["xyz"]):
            yield tactile_native_message(t, int(s), int(q), xyz)


def export_mcap(source: Path | str, out_file: Path | str, *, include_calibration: bool = False,
                progress: bool = True) -> McapSummary:
    source, out = Path(source), Path(out_file)
    if out.exists():
        raise UserError(f"{out} already exists; an export is never written over: remove it or pass another --out")
    if out.suffix != ".mcap":
        raise UserError(f"{out}: name the output FILE.mcap")
    trials = trials_of(source, include_calibration)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.partial-{os.getpid()}")
    tmp.unlink(missing_ok=True)
    summary = McapSummary(out=out)
    started = time.perf_counter()
    context = foxglove.Context()
    channels = ChannelSet(context)
    writer = foxglove.open_mcap(tmp, context=context)
    bar = None
    if progress:
        bar = tqdm(total=len(trials), desc=f"export mcap {out.name}", unit="trial")
    spans: list[tuple[float, float, str]] = []
    try:
        for trial in trials:
            for msg in trial_messages(trial):
                channels.log(msg)
                summary.messages += 1
            writer.write_metadata(f"trial {trial.object}/{trial.path.name}", trial_info(trial))
            if trial.frames:
                name = f"{trial.object}/{trial.path.name}"
                t = (trial.frames[0]["t"], trial.frames[-1]["t"])
                summary.overlapping += [f"{name} and {o}" for a, b, o in spans if t[0] <= b and a <= t[1]]
                spans.append((*t, name))
            summary.trials += 1
            summary.frames += trial.n_frames
            if bar is not None:
                bar.update(1)
        writer.close()
        channels.close()
        os.rename(tmp, out)
    except BaseException:
        try:
            writer.close()
        finally:
            tmp.unlink(missing_ok=True)
        raise
    finally:
        if bar is not None:
            bar.close()
    summary.seconds = time.perf_counter() - started
    return summary
