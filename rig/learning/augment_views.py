"""Augmented views of a trial's images that a frozen-feature cache can hold (issue 16: the `+aug` row option).

Why views and not on-the-fly augmentation: the backbone is frozen and its features are cached once per frame
(rig.learning.features), so an epoch never sees an image. A transformed copy of every training frame, run
through the same backbone once, is a second cache ("view") the training loop can draw from instead. A window
is drawn whole from one view (rig.learning.window_bank), so the frames of a window share one transform and
the change between them, the slip signal, is untouched by it.

The views (each image source that goes through the backbone has them: the camera, the GelSight frames):

- `hflip`: mirrored left-right (a grasp mirrored is still the same grasp; gravity stays down);
- `crop`: a crop of 80-95 % of each side at a random offset (the preprocessing resizes it back);
- `jitter`: brightness and contrast, v' = a v + b with a in [0.8, 1.2] and b in [-20, 20] levels, clipped.

The random parameters are fixed per trial and view (seeded by crc32 of "object/trial/view"), so every frame of
a trial gets the same transform and a cache rebuilt later holds the same features.
"""
from __future__ import annotations

import zlib

import numpy as np

VIEWS = ("hflip", "crop", "jitter")
VIEW_SEPARATOR = "@"
CROP_SIDE = (0.80, 0.95)          # fraction of each side a crop keeps
JITTER_GAIN = (0.8, 1.2)
JITTER_OFFSET = (-20.0, 20.0)     # grey levels


def view_source(base: str, view: str) -> str:
    """The feature-cache source name of `view` of the image source `base` ("color@hflip")."""
    if view not in VIEWS:
        raise ValueError(f"unknown augmentation view {view!r} ({', '.join(VIEWS)})")
    return f"{base}{VIEW_SEPARATOR}{view}"


def _rng(trial, view: str) -> np.random.Generator:
    return np.random.default_rng(zlib.crc32(f"{trial.object}/{trial.path.name}/{view}".encode()))


def augment(image: np.ndarray, view: str, rng: np.random.Generator) -> np.ndarray:
    """One view of an RGB uint8 (H, W, 3) image; `rng` draws the view's parameters (the same per trial)."""
    if view == "hflip":
        return np.ascontiguousarray(image[:, ::-1])
    if view == "crop":
        h, w = image.shape[:2]
        ch, cw = (max(1, int(round(s * rng.uniform(*CROP_SIDE)))) for s in (h, w))
        y, x = int(rng.integers(0, h - ch + 1)), int(rng.integers(0, w - cw + 1))
        return np.ascontiguousarray(image[y:y + ch, x:x + cw])
    if view == "jitter":
        a, b = rng.uniform(*JITTER_GAIN), rng.uniform(*JITTER_OFFSET)
        return np.clip(image.astype(np.float32) * a + b, 0, 255).astype(np.uint8)
    raise ValueError(f"unknown augmentation view {view!r} ({', '.join(VIEWS)})")


def view_loader(load_base, view: str):
    """(trial, frame) -> RGB image of `view`, over `load_base(trial, frame)`, the base source's image."""
    def load(trial, frame: int) -> np.ndarray:
        return augment(load_base(trial, frame), view, _rng(trial, view))
    return load
