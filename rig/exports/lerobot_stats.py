"""Feature statistics as LeRobot datasets define them: per episode (in the episode table) and for the whole
dataset (meta/stats.json), each `{min, max, mean, std, count, q01, q10, q50, q90, q99}`.

- A numeric feature: over the episode's frames, element by element, so every statistic has the feature's
  shape; `std` is the population standard deviation, quantiles are numpy's linear ones.
- A camera: per colour channel, in [0, 1] (values / 255), shape (3, 1, 1), over the pixels of every frame at
  a stride of IMAGE_STRIDE in both directions (LeRobot also reduces frames to ~150 px before its statistics).
  The pixels are counted in a 256-bin histogram per channel, so the quantiles are exact: the smallest value
  whose cumulative share reaches q (numpy's "inverted_cdf").
- `count` is the number of frames, shape (1,).
- The dataset's statistics combine the episodes' without holding them: min of mins, max of maxes, the
  count-weighted mean, the pooled standard deviation (the episodes' variances plus the spread of their means),
  and the count-weighted mean of each quantile (exact quantiles would need every frame at once).
"""
from __future__ import annotations

import numpy as np

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count") + QUANTILE_KEYS
IMAGE_STRIDE = 4


def numeric_stats(values: np.ndarray) -> dict[str, np.ndarray]:
    """values: (T, *shape) for one episode -> each statistic with the feature's shape (count: (1,))."""
    x = np.asarray(values, dtype=np.float64)
    out = {"min": x.min(axis=0), "max": x.max(axis=0), "mean": x.mean(axis=0), "std": x.std(axis=0),
           "count": np.array([x.shape[0]], dtype=np.int64)}
    qs = np.quantile(x, QUANTILES, axis=0)
    for key, q in zip(QUANTILE_KEYS, qs):
        out[key] = q
    return out


class ImageStats:
    """Per-channel histograms of one episode's frames (strided pixels), fed frame by frame."""

    def __init__(self):
        self.hist = np.zeros((3, 256), dtype=np.int64)
        self.frames = 0

    def add(self, rgb: np.ndarray) -> None:
        px = rgb[::IMAGE_STRIDE, ::IMAGE_STRIDE].reshape(-1, 3)
        for c in range(3):
            self.hist[c] += np.bincount(px[:, c], minlength=256)
        self.frames += 1

    def result(self) -> dict[str, np.ndarray]:
        levels = np.arange(256, dtype=np.float64)
        n = self.hist.sum(axis=1)
        mean = (self.hist * levels).sum(axis=1) / n
        var = (self.hist * levels ** 2).sum(axis=1) / n - mean ** 2
        cdf = np.cumsum(self.hist, axis=1)
        out = {"min": np.array([levels[np.nonzero(h)[0][0]] for h in self.hist]),
               "max": np.array([levels[np.nonzero(h)[0][-1]] for h in self.hist]),
               "mean": mean, "std": np.sqrt(np.maximum(var, 0.0))}
        for key, q in zip(QUANTILE_KEYS, QUANTILES):
            out[key] = np.array([float(np.searchsorted(cdf[c], q * n[c], side="left")) for c in range(3)])
        out = {k: (v / 255.0).reshape(3, 1, 1) for k, v in out.items()}
        out["count"] = np.array([self.frames], dtype=np.int64)
        return out


class StatsAggregate:
    """The dataset's statistics of one feature, accumulated episode by episode in constant memory."""

    def __init__(self):
        self.n = 0
        self._sum = self._sumsq = self._min = self._max = None
        self._q: dict[str, np.ndarray] = {}

    def add(self, stats: dict[str, np.ndarray]) -> None:
        c = int(stats["count"][0])
        mean, std = np.asarray(stats["mean"], dtype=np.float64), np.asarray(stats["std"], dtype=np.float64)
        if self.n == 0:
            self._sum, self._sumsq = c * mean, c * (std ** 2 + mean ** 2)
            self._min, self._max = np.array(stats["min"], dtype=np.float64), np.array(stats["max"], dtype=np.float64)
            self._q = {k: c * np.asarray(stats[k], dtype=np.float64) for k in QUANTILE_KEYS}
        else:
            self._sum = self._sum + c * mean
            self._sumsq = self._sumsq + c * (std ** 2 + mean ** 2)
            self._min = np.minimum(self._min, stats["min"])
            self._max = np.maximum(self._max, stats["max"])
            for k in QUANTILE_KEYS:
                self._q[k] = self._q[k] + c * np.asarray(stats[k], dtype=np.float64)
        self.n += c

    def result(self) -> dict[str, np.ndarray]:
        mean = self._sum / self.n
        std = np.sqrt(np.maximum(self._sumsq / self.n - mean ** 2, 0.0))
        out = {"min": self._min, "max": self._max, "mean": mean, "std": std,
               "count": np.array([self.n], dtype=np.int64)}
        out.update({k: v / self.n for k, v in self._q.items()})
        return out


def as_lists(stats: dict[str, np.ndarray]) -> dict[str, list]:
    return {k: np.asarray(stats[k]).tolist() for k in STAT_KEYS}
