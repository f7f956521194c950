"""Neural networks of rig: frozen image backbones and the SlipNet family (cnn-mstcn, cnn-tcn, cnn-lstm).

A model is described by a *spec*: a plain dict of SlipNet's constructor arguments (JSON- and
`torch.load(weights_only=True)`-safe). `model_spec(...)` fills the defaults, `build_model(spec)` builds the
network, and checkpoints (rig.models.checkpoint) store the spec beside the state dict so a run can be rebuilt
without knowing its flags. Backbones are imported from rig.models.backbones (they pull in OpenCV).
"""

from __future__ import annotations

import copy

from torch import nn

from rig.models.slip_net import ARCHS, MODALITIES, SPEC_DEFAULTS, TACTILE_KINDS, SlipNet

__all__ = ["ARCHS", "MODALITIES", "TACTILE_KINDS", "SPEC_DEFAULTS", "SlipNet", "build_model", "count_parameters",
           "model_spec"]


def model_spec(arch: str = "cnn-mstcn", modality: str = "both", visual_dim: int | None = 512, **overrides) -> dict:
    """A complete spec: SPEC_DEFAULTS with the given values; unknown keys raise ValueError."""
    spec = copy.deepcopy(SPEC_DEFAULTS)
    unknown = sorted(set(overrides) - set(spec))
    if unknown:
        raise ValueError(f"unknown model spec key(s): {', '.join(unknown)}; known: {', '.join(spec)}")
    spec.update(arch=arch, modality=modality, visual_dim=visual_dim)
    for key, value in overrides.items():
        spec[key] = list(value) if isinstance(value, tuple) else value
    return spec


def build_model(spec: dict) -> SlipNet:
    """Build the SlipNet a spec describes (missing keys take SPEC_DEFAULTS). Bad values raise ValueError."""
    if not isinstance(spec, dict):
        raise ValueError(f"a model spec is a dict, got {type(spec).__name__}")
    full = model_spec(**{k: v for k, v in spec.items()})
    args = dict(full)
    return SlipNet(args.pop("arch"), args.pop("modality"), **args)


def count_parameters(model: nn.Module, trainable_only: bool = True) -> int:
    """Number of (trainable, by default) scalar parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
