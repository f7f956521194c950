"""Pair runs, bags and the nested-bag selection of `rig experiment li2018`: a less noisy nested rule.

Why: with 8 objects, choosing a configuration (or an epoch) on the ONE validation object of a fold ranks the
configurations little better than chance (docs/RESULTS.md). Instead, one run per configuration is trained for
every pair {a, b} of objects on the other objects, for the fixed number of epochs, keeping the LAST epoch (an
epoch choice would need an object to look at). Its log-odds on the windows of a and of b are kept. For the
outer fold that tests object o, the runs of the pairs {o, a} never saw o, and each never saw its a either:

- the inner score of a configuration is its accuracy over the windows of every other object a, each scored by
  the run of pair {o, a}; the chosen configuration has the best inner score (ties: lower inner log-loss, then
  the earlier candidate);
- the prediction on o is the mean log-odds over the runs of the pairs {o, a}: a bag of n - 1 models, none of
  which saw o.

Fold o's choice reads only the windows of the other objects; o's own windows enter only its final prediction.
A pair run's result (OUT/pairs/<config>/<a>+<b>/result.json) holds `windows`: object -> {trial, start, y_true,
log_odds} for its two held-out objects.
"""
from __future__ import annotations

import math
from itertools import combinations

import numpy as np

from rig.errors import UserError
from rig.learning.evaluate import compute_metrics

NESTED_BAG = "nested bag"
BAG_PREFIX = "bag:"


def pair_key(a: str, b: str) -> str:
    """The folder name of the pair {a, b}, the same whichever order they are named in."""
    return "+".join(sorted((a, b)))


def pair_plan(objects: list[str]) -> list[dict]:
    """Every pair of objects held out together; each run trains on all the others (at least one)."""
    objects = sorted(objects)
    if len(objects) < 3:
        raise UserError(f"pair runs hold two objects out and train on the rest: they need at least 3 objects; "
                        f"the data holds {len(objects)}")
    return [{"key": pair_key(a, b), "held_out": [a, b], "train": [o for o in objects if o not in (a, b)]}
            for a, b in combinations(objects, 2)]


def log_loss(y: np.ndarray, z: np.ndarray) -> float:
    """Mean binary cross-entropy of labels y (1 = stable) under log-odds z."""
    return float(np.mean(np.logaddexp(0.0, -z) * y + np.logaddexp(0.0, z) * (1 - y)))


def inner_score(runs: dict[str, dict], test: str, objects: list[str]) -> dict:
    """One configuration's score for the outer fold testing `test`: every other object's windows, each scored
    by the run of the pair {test, that object}. `runs`: pair key -> pair result. Reads nothing of `test`."""
    y, z = [], []
    for a in objects:
        if a != test:
            w = runs[pair_key(test, a)]["windows"][a]
            y += w["y_true"]
            z += w["log_odds"]
    y, z = np.asarray(y), np.asarray(z, dtype=float)
    return {"accuracy": float(np.mean((z > 0) == (y == 1))), "loss": log_loss(y, z), "n": int(len(y))}


def _members(runs: dict[str, dict], test: str, objects: list[str]) -> list[dict]:
    return [runs[pair_key(test, a)] for a in objects if a != test]


def _cost_share(members: list[dict]) -> dict:
    """Half of the members' training time: every pair run is a member of two folds' bags, so the shares of a
    row's folds add up to the time of its pair runs."""
    return {k: sum(m.get(k) or 0.0 for m in members) / 2 for k in ("seconds", "cpu_seconds")}


def bag_fold(name: str, runs: dict[str, dict], test: str, objects: list[str]) -> dict:
    """The fold result (the shape summarize reads) of the bag of the runs of the pairs {test, a}: mean log-odds
    on test's windows; val_acc / val_loss are the configuration's inner score."""
    members = _members(runs, test, objects)
    windows = [m["windows"][test] for m in members]
    for w in windows[1:]:
        if (w["trial"], w["start"], w["y_true"]) != (windows[0]["trial"], windows[0]["start"], windows[0]["y_true"]):
            raise ValueError(f"bag {name} fold {test}: its pair runs saw different windows of {test}")
    z = np.mean([np.asarray(w["log_odds"], dtype=float) for w in windows], axis=0)
    y_true = windows[0]["y_true"]
    y_pred = (z > 0).astype(int).tolist()
    inner = inner_score(runs, test, objects)
    return {"row": name, "test": test, "val": None, "train": sorted(set(objects) - {test}),
            "members": sorted(m["key"] for m in members), "best_epoch": None,
            "val_acc": inner["accuracy"], "val_loss": inner["loss"], "metrics": compute_metrics(y_true, y_pred),
            "windows": {"trial": windows[0]["trial"], "start": windows[0]["start"], "y_true": y_true,
                        "y_pred": y_pred, "log_odds": [round(float(v), 5) for v in z],
                        "p_stable": [round(float(1 / (1 + math.exp(-v))), 5) for v in z]},
            **_cost_share(members)}


def nested_bag(candidates: list[str], runs: dict[str, dict[str, dict]], objects: list[str]) -> list[dict]:
    """Per outer fold: the candidate configuration with the best inner score (ties: lower inner log-loss, then
    the earlier candidate), and that configuration's bag as the fold's prediction. `runs`: configuration ->
    pair key -> pair result. A fold's time is its share of every candidate's pair runs."""
    out = []
    for test in sorted(objects):
        best = None
        for i, name in enumerate(candidates):
            s = inner_score(runs[name], test, objects)
            key = (s["accuracy"], -s["loss"], -i)
            if best is None or key > best[0]:
                best = (key, name)
        chosen = bag_fold(NESTED_BAG, runs[best[1]], test, objects)
        shares = [_cost_share(_members(runs[name], test, objects)) for name in candidates]
        out.append({**chosen, "chosen": best[1], **{k: sum(s[k] for s in shares) for k in shares[0]}})
    return out
