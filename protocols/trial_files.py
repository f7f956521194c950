"""The trial format: the one module that writes and reads recorded grasps (documented in README.md).

```
DATA/<object>/trial_000/            a completed trial (written as trial_000.partial/ first)
    meta.json                       format_version, object, trial, backend, label, evidence, sync, ...
    frames.csv                      one row per 30 Hz frame (FRAME_COLUMNS)
    color/000000.jpg ...            640x480 RGB frames, one per row of frames.csv
    tactile.npy                     uint16 (T, 2, 4, 4, 3) raw X/Y/Z counts per frame, sensor 0 = left finger
    tactile_raw.npz                 native-rate samples: t (N,), sensor (N,), seq (N,), xyz (N, 4, 4, 3)
```

Crash safety: everything goes into `<name>.partial/`; `commit()` fsyncs every file and the folder, writes
meta.json last, and renames the folder to its final name in one step. A folder without `.partial` is therefore
always complete; a `.partial` folder is the leftover of an interrupted trial and is never read as data.
"""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

FORMAT_VERSION = 1
READABLE_VERSIONS = (1,)
PARTIAL_SUFFIX = ".partial"
FRAME_COLUMNS = ["frame", "t", "cam_seq", "cam_t_device_ms", "phase", "gripper_mm", "z_mm",
                 "tactile_age_ms_0", "tactile_age_ms_1"]
JPEG_QUALITY = 95


class TrialFormatError(ValueError):
    """A folder that is not a readable trial; the message names the file."""


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY | os.O_DIRECTORY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write a small file so that readers see the old or the new content, never a torn one."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def atomic_write_json(path: Path, obj) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False, default=_json_default) + "\n").encode())


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON-serialisable: {type(o).__name__}")


def trial_name(index: int) -> str:
    return f"trial_{index:03d}"


def encode_jpeg(image_rgb: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(image_rgb, cv2.COLOR_RGB2BGR),
                           [cv2.IMWRITE_JPEG_QUALITY, JPEG_QUALITY])
    if not ok:
        raise IOError("JPEG encoding failed")
    return buf.tobytes()


class TrialWriter:
    """Writes one trial into `<final>.partial/`, then `commit()` makes it appear under `final` atomically.

    Frames may be added from a writer thread while acquisition runs (`add_frame` only touches its own file).
    """

    def __init__(self, final_dir: Path | str, overwrite_partial: bool = True):
        self.final_dir = Path(final_dir)
        if self.final_dir.exists():
            raise FileExistsError(f"{self.final_dir} already holds a completed trial; it is never overwritten")
        self.partial_dir = self.final_dir.with_name(self.final_dir.name + PARTIAL_SUFFIX)
        if self.partial_dir.exists():
            if not overwrite_partial:
                raise FileExistsError(f"{self.partial_dir} exists")
            shutil.rmtree(self.partial_dir)
        (self.partial_dir / "color").mkdir(parents=True)
        self._written: list[Path] = []

    # -- pieces ---------------------------------------------------------------------------------------------
    def add_frame(self, index: int, image_rgb: np.ndarray | None = None, jpeg: bytes | None = None) -> None:
        data = jpeg if jpeg is not None else encode_jpeg(image_rgb)
        path = self.partial_dir / "color" / f"{index:06d}.jpg"
        path.write_bytes(data)
        self._written.append(path)

    def write_frames(self, rows: list[dict]) -> None:
        path = self.partial_dir / "frames.csv"
        with open(path, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=FRAME_COLUMNS, extrasaction="ignore")
            w.writeheader()
            for row in rows:
                w.writerow({k: _fmt(row.get(k, "")) for k in FRAME_COLUMNS})
        self._written.append(path)

    def write_tactile(self, tactile: np.ndarray) -> None:
        tactile = np.asarray(tactile)
        if tactile.dtype != np.uint16 or tactile.ndim != 5 or tactile.shape[2:] != (4, 4, 3):
            raise ValueError(f"tactile must be uint16 (T, S, 4, 4, 3), got {tactile.dtype} {tactile.shape}")
        path = self.partial_dir / "tactile.npy"
        np.save(path, tactile)
        self._written.append(path)

    def write_tactile_raw(self, t: np.ndarray, sensor: np.ndarray, seq: np.ndarray, xyz: np.ndarray) -> None:
        path = self.partial_dir / "tactile_raw.npz"
        np.savez(path, t=np.asarray(t, dtype=np.float64), sensor=np.asarray(sensor, dtype=np.int8),
                 seq=np.asarray(seq, dtype=np.int64), xyz=np.asarray(xyz, dtype=np.uint16).reshape(-1, 4, 4, 3))
        self._written.append(path)

    def write_extra(self, relpath: str, data: bytes) -> None:
        """Any further file of the trial (monitor.csv, a preview); part of the same atomic commit."""
        path = self.partial_dir / relpath
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
        self._written.append(path)

    # -- end ------------------------------------------------------------------------------------------------
    def commit(self, meta: dict) -> Path:
        """Write meta.json last, fsync everything, rename `.partial` to the final name."""
        meta = {"format_version": FORMAT_VERSION, **meta}
        meta_path = self.partial_dir / "meta.json"
        meta_path.write_text(json.dumps(meta, indent=2, default=_json_default) + "\n")
        for path in self._written + [meta_path]:
            _fsync_file(path)
        fsync_dir(self.partial_dir / "color")
        fsync_dir(self.partial_dir)
        os.rename(self.partial_dir, self.final_dir)
        fsync_dir(self.final_dir.parent)
        return self.final_dir

    def abort(self, reason: str) -> Path:
        """Leave the partial folder, marked with why it stopped (it is resumable work, never data)."""
        (self.partial_dir / "INCOMPLETE").write_text(reason.strip() + "\n")
        return self.partial_dir

    def discard(self) -> None:
        shutil.rmtree(self.partial_dir, ignore_errors=True)


def _fmt(value):
    if isinstance(value, float):
        return f"{value:.6f}".rstrip("0").rstrip(".") if value == value else "nan"
    return value


# ------------------------------------------------------------------------------------------------------ reading


@dataclass
class Trial:
    """A completed trial on disk. Arrays are loaded on first use."""

    path: Path
    meta: dict

    @property
    def object(self) -> str:
        return self.meta["object"]

    @property
    def label(self) -> int:
        return int(self.meta["label"])

    @property
    def evidence_label(self) -> int | None:
        ev = self.meta.get("evidence") or {}
        lab = ev.get("label")
        return None if lab is None else int(lab)

    @property
    def flagged(self) -> bool:
        return bool(self.meta.get("flags"))

    @property
    def valid_frames(self) -> tuple[int, int]:
        first, last = self.meta["valid_frames"]
        return int(first), int(last)

    @cached_property
    def frames(self) -> list[dict]:
        path = self.path / "frames.csv"
        try:
            with open(path, newline="") as f:
                rows = list(csv.DictReader(f))
        except FileNotFoundError:
            raise TrialFormatError(f"{path}: missing") from None
        out = []
        for r in rows:
            row = {}
            for k, v in r.items():
                if k == "phase":
                    row[k] = v
                elif k in ("frame", "cam_seq"):
                    row[k] = int(v)
                else:
                    row[k] = float(v) if v not in ("", None) else float("nan")
            out.append(row)
        return out

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def column(self, name: str) -> np.ndarray:
        return np.array([r[name] for r in self.frames])

    def image_path(self, index: int) -> Path:
        return self.path / "color" / f"{index:06d}.jpg"

    def image(self, index: int) -> np.ndarray:
        """RGB uint8 (H, W, 3)."""
        path = self.image_path(index)
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise TrialFormatError(f"{path}: missing or unreadable frame")
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def tactile(self) -> np.ndarray:
        """uint16 (T, S, 4, 4, 3) raw counts, one reading per frame."""
        path = self.path / "tactile.npy"
        try:
            return np.load(path)
        except FileNotFoundError:
            raise TrialFormatError(f"{path}: missing") from None

    def tactile_baseline(self) -> np.ndarray:
        """float (S, 4, 4, 3) per-taxel baseline recorded before contact."""
        return np.asarray(self.meta["tactile_baseline"], dtype=np.float64)

    def tactile_raw(self) -> dict[str, np.ndarray]:
        with np.load(self.path / "tactile_raw.npz") as z:
            return {k: z[k] for k in z.files}


def read_trial(path: Path | str) -> Trial:
    path = Path(path)
    if path.name.endswith(PARTIAL_SUFFIX):
        raise TrialFormatError(f"{path}: an interrupted trial (.partial), not data")
    meta_path = path / "meta.json"
    try:
        meta = json.loads(meta_path.read_text())
    except FileNotFoundError:
        raise TrialFormatError(f"{meta_path}: missing (not a trial folder)") from None
    except json.JSONDecodeError as exc:
        raise TrialFormatError(f"{meta_path}: not valid JSON ({exc})") from None
    version = meta.get("format_version")
    if version not in READABLE_VERSIONS:
        raise TrialFormatError(f"{meta_path}: format_version {version!r} is not one this rig reads "
                               f"({', '.join(map(str, READABLE_VERSIONS))})")
    for key in ("object", "trial", "label", "valid_frames"):
        if key not in meta:
            raise TrialFormatError(f"{meta_path}: missing key '{key}'")
    return Trial(path=path, meta=meta)


def list_trials(data_dir: Path | str, objects: list[str] | None = None,
                include_calibration: bool = False) -> list[Trial]:
    """Every completed trial under DATA (sorted by object, then trial); `.partial` folders are skipped."""
    data_dir = Path(data_dir)
    out: list[Trial] = []
    if not data_dir.is_dir():
        return out
    for obj_dir in sorted(p for p in data_dir.iterdir() if p.is_dir()):
        if objects is not None and obj_dir.name not in objects:
            continue
        candidates = sorted(obj_dir.glob("trial_*"))
        if include_calibration:
            candidates += sorted((obj_dir / "calibration").glob("attempt_*"))
        for tdir in candidates:
            if tdir.is_dir() and not tdir.name.endswith(PARTIAL_SUFFIX) and (tdir / "meta.json").exists():
                out.append(read_trial(tdir))
    return out
