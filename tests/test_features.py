"""The feature cache: once per frame, keyed, resumable, sharded across ranks."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from protocols.trial_files import read_trial
from rig.learning.datasets import build_dataset
from rig.learning.features import FeatureCache, window_needs
from tests.conftest_learning import TinyBackbone, make_data, tiny_preprocess


@pytest.fixture()
def ds(tmp_path):
    data = make_data(tmp_path / "data", objects={"p": "prism", "q": "prism", "s": "sphere"}, trials_per_label=1,
                     n_valid=7)
    return build_dataset(data, tmp_path / "ds", seq_len=5, test_objects="p", val_objects="q")


def _cache(ds, backbone, pid="tiny"):
    return FeatureCache(ds.root, backbone, ds.data_dir, preprocess=tiny_preprocess, preprocess_id=pid)


def test_each_frame_computed_once_and_matches_backbone(ds):
    bb = TinyBackbone()
    cache = _cache(ds, bb)
    needs = window_needs(ds)
    n_frames = sum(len(v) for v in needs.values())
    assert n_frames == 6 * 7                     # 6 trials x 7 valid frames; frames outside are never computed
    assert cache.build(needs, batch_size=4, progress=False) == n_frames
    assert bb.frames_seen == n_frames and bb.calls == sum(-(-len(v) // 4) for v in needs.values())
    assert cache.build(needs, progress=False) == 0 and bb.frames_seen == n_frames
    rel = ds.trials()[0]["path"]
    first = ds.trials()[0]["valid_frames"][0]
    got = cache.load(rel, [first + 2, first])
    trial = read_trial(ds.data_dir / rel)
    want = bb(tiny_preprocess(np.stack([trial.image(first + 2), trial.image(first)]))).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-6)
    with pytest.raises(KeyError):
        cache.load(rel, [0])                     # a pre-contact frame no window uses


def test_key_separates_weights_and_preprocessing(ds):
    a, b = TinyBackbone(), TinyBackbone()
    b.weights_id = "other"
    ka, kb, kc = _cache(ds, a).key, _cache(ds, b).key, _cache(ds, a, pid="tiny-v2").key
    assert len({ka, kb, kc}) == 3 and "other" in kb and "tiny-v2" in kc


def test_interrupted_build_resumes_only_missing(ds):
    bb = TinyBackbone()
    cache = _cache(ds, bb)
    needs = window_needs(ds)
    cache.build(needs, progress=False)
    victim = sorted(needs)[2]
    cache.path_for(victim).unlink()
    cache.path_for(sorted(needs)[3]).write_bytes(b"torn")           # a file cut short counts as missing
    before = bb.frames_seen
    assert cache.missing(needs).keys() == {victim, sorted(needs)[3]}
    assert cache.build(needs, progress=False) == 14 and bb.frames_seen - before == 14


def test_ranks_share_disjoint_trials(ds):
    needs = window_needs(ds)
    bbs = [TinyBackbone(), TinyBackbone()]
    done = [_cache(ds, bb).build(needs, progress=False, rank=r, world_size=2) for r, bb in enumerate(bbs)]
    assert sum(done) == 42 and all(d > 0 for d in done)
    assert not _cache(ds, TinyBackbone()).missing(needs)


def test_real_backbone_features_are_cached(ds):
    from rig.models.backbones import build_backbone
    bb = build_backbone("resnet18", None)
    cache = FeatureCache(ds.root, bb, ds.data_dir)
    needs = {ds.trials()[0]["path"]: [3, 4]}
    assert cache.build(needs, progress=False) == 2
    feats = cache.load(ds.trials()[0]["path"], [3, 4])
    assert feats.shape == (2, bb.feature_dim) and np.isfinite(feats).all()
    assert "resnet18__random__" in cache.key
    trial = read_trial(ds.data_dir / ds.trials()[0]["path"])
    from rig.models.backbones import imagenet_preprocess
    with torch.no_grad():
        want = bb(imagenet_preprocess(trial.image(4)[None])).numpy()
    np.testing.assert_allclose(feats[1:], want, rtol=1e-4, atol=1e-5)
