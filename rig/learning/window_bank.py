"""One split's model inputs held in memory (cached backbone features, encoded tactile readings) and the
windows over them, so a training batch is one gather per modality and an epoch never runs the backbone;
`predict` runs a model over a whole bank."""
from __future__ import annotations

import copy

import numpy as np
import torch
from torch import nn

from protocols.trial_files import read_trial
from rig.errors import UserError
from rig.learning.datasets import Dataset, tactile_handler, trial_frames
from rig.learning.features import FeatureCache, window_needs
from rig.learning.object_norm import standardise_per_object


class WindowBank:
    """One split's inputs in memory: per-frame visual features and tactile inputs stacked over trials, and for
    each window the row indices of its frames. `batch(ids)` is one gather per modality.

    Tactile input is the encoded XELA readings (array kind) or, for optical tactile frames, their cached
    backbone features from `tactile_cache` (when None: a cache of the same backbone as `cache`, built for this
    split where frames are missing).

    views: augmented views (rig.learning.augment_views), each a (camera cache, optical tactile cache) pair of
    the same frames transformed (None: that modality has no such view). `batch(ids, augment=True)` draws each
    window whole from the original or one of the views, the same one for both modalities.

    object_norm: every input dimension standardised per object over the split's frames of that object
    (rig.learning.object_norm; transductive for a held-out object); norm_other_grasps: each grasp by the
    object's other grasps only."""

    def __init__(self, ds: Dataset, split: str, cache=None, tactile: bool = True, tactile_cache=None,
                 views: tuple = (), object_norm: bool = False, norm_other_grasps: bool = False):
        trials = ds.trials(split)
        if not trials:
            raise UserError(f"the {split} split of {ds.root} is empty")
        self.split = split
        offsets, row = {}, 0
        grasp_rows: dict[str, list[tuple[int, int]]] = {}      # object -> each of its trials' (start, stop) rows
        for t in trials:
            first, last = trial_frames(t)
            offsets[t["path"]] = (row, first)
            grasp_rows.setdefault(t["object"], []).append((row, row + last - first + 1))
            row += last - first + 1
        handler = tactile_handler(ds.tactile_kind) if tactile else None
        if handler is not None and handler.image_source:
            tactile_cache = tactile_cache or _sibling_cache(ds, cache, handler.image_source, split)
            self._tactile_views = _cached_rows(tactile_cache, [tc for _, tc in views], trials)
        elif handler is not None:
            arrays = []
            for t in trials:
                first, last = trial_frames(t)
                arrays.append(handler.load(read_trial(ds.data_dir / t["path"]), ds.sensors)[first:last + 1])
            self._tactile_views = torch.from_numpy(np.concatenate(arrays))[None]
        else:
            self._tactile_views = None
        self._visual_views = None if cache is None else _cached_rows(cache, [vc for vc, _ in views], trials)
        if object_norm:
            self._visual_views, self._tactile_views = (
                None if v is None else standardise_per_object(v, grasp_rows, exclude_own_grasp=norm_other_grasps)
                for v in (self._visual_views, self._tactile_views))
        # (1 + V, N, D) per modality: the original frames' rows first, then each view's (no views: V = 0)
        self.visual = None if self._visual_views is None else self._visual_views[0]
        self.tactile = None if self._tactile_views is None else self._tactile_views[0]
        self.n_views = 1 + len(views)
        self.seq_len = ds.seq_len
        self._offsets = offsets
        self._set_windows(ds.windows(split))

    def _set_windows(self, windows: list[dict]) -> None:
        offsets = self._offsets
        steps = torch.arange(self.seq_len)
        base = torch.tensor([offsets[w["trial"]][0] + w["start"] - offsets[w["trial"]][1] for w in windows])
        self.index = base[:, None] + steps[None, :]
        self.labels = torch.tensor([w["label"] for w in windows], dtype=torch.long)
        self.objects = [w["object"] for w in windows]
        self.categories = [w["category"] for w in windows]
        self.trials = [w["trial"] for w in windows]
        self.starts = [w["start"] for w in windows]

    def select(self, windows: list[dict]) -> "WindowBank":
        """The same loaded inputs (shared, not copied) with other windows over the same trials' frames: one
        load serves a lead-in dataset's windows and every lift window of its trials (rig evaluate)."""
        other = copy.copy(self)
        missing = sorted({w["trial"] for w in windows} - set(self._offsets))
        if missing:
            raise ValueError(f"windows of trials not loaded in this bank: {', '.join(missing[:3])}")
        other._set_windows(windows)
        return other

    def __len__(self) -> int:
        return len(self.labels)

    def batch(self, ids: torch.Tensor, device: torch.device, augment: bool = False):
        """(visual, tactile, labels) of the windows `ids`; augment: each window from a view drawn at random
        (torch's RNG, which the training loop seeds per epoch), else from the original frames."""
        rows = self.index[ids]
        which = torch.randint(self.n_views, (len(ids), 1)) if augment and self.n_views > 1 else None
        v = _gather(self._visual_views, rows, which)
        t = _gather(self._tactile_views, rows, which)
        return (None if v is None else v.to(device, non_blocking=True),
                None if t is None else t.to(device, non_blocking=True), self.labels[ids].to(device))


def _cached_rows(cache, view_caches: list, trials: list[dict]) -> torch.Tensor:
    """(1 + V, N, D): the features of the trials' frames from `cache`, then from each view's cache, stacked in the
    bank's row order (V = 0 where no view has a cache for this modality)."""
    if all(c is None for c in view_caches):
        view_caches = []
    if any(c is None for c in view_caches):
        raise ValueError("every augmented view needs a cache for each modality that has one")
    stacked = []
    for cache in [cache] + view_caches:
        rows = []
        for t in trials:
            first, last = trial_frames(t)
            rows.append(cache.load(t["path"], list(range(first, last + 1))))
        stacked.append(torch.from_numpy(np.concatenate(rows)))
    return stacked[0][None] if len(stacked) == 1 else torch.stack(stacked)     # no views: no copy


def _gather(views: torch.Tensor | None, rows: torch.Tensor, which: torch.Tensor | None):
    """The windows' rows from the original (which None, or a modality without views) or each window's drawn
    view."""
    if views is None:
        return None
    if which is None or len(views) == 1:
        return views[0][rows]
    return views[which.expand_as(rows), rows]


def _sibling_cache(ds: Dataset, cache, source: str, split: str):
    """The cache of `cache`'s backbone over another image source, complete for `split`."""
    if cache is None:
        raise UserError(f"dataset {ds.root} has {ds.tactile_kind} tactile frames: they need the image backbone's "
                        f"features (pass the run's backbone; tactile-only optical runs need a tactile cache)")
    other = FeatureCache(ds.cache_root, cache.backbone, ds.data_dir, preprocess=cache.preprocess,
                         preprocess_id=cache.preprocess_id, device=cache.device, source=source)
    other.build(window_needs(ds, (split,)), progress=False)
    return other


def predict(model: nn.Module, bank: WindowBank, device: torch.device, batch_size: int = 512):
    """(probabilities (N, 2), mean cross-entropy) over a whole bank, in eval mode."""
    was_training = model.training
    model.eval()
    probs, loss = [], 0.0
    with torch.no_grad():
        for start in range(0, len(bank), batch_size):
            ids = torch.arange(start, min(start + batch_size, len(bank)))
            v, t, y = bank.batch(ids, device)
            logits = model(v, t)
            loss += nn.functional.cross_entropy(logits, y, reduction="sum").item()
            probs.append(torch.softmax(logits.float(), dim=1).cpu())
    model.train(was_training)
    return torch.cat(probs), loss / max(1, len(bank))
