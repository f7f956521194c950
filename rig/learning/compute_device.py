"""Where torch computes: `--device cpu|cuda|auto` for training, the feature cache and the live monitor.

CPU is the default everywhere and the tests' path; `auto` takes the first CUDA GPU torch sees, else the CPU;
`cuda` without a visible GPU is a one-line error, never a silent fallback. On a GPU, TF32 matrix and
convolution kernels are switched off: they round inputs to 10 mantissa bits, and the features of a frozen
backbone must stay within the tolerance of the CPU's fp32 ones (a cache built on one device is read on
another: its key does not name the device).

torch is imported where a device is picked, not at the top: the CLI registers `--device` from here, and
`rig --help` must not load torch.
"""
from __future__ import annotations

from rig.errors import UserError

DEVICES = ("cpu", "cuda", "auto")
DEFAULT_DEVICE = "cpu"


def add_device_arg(parser, flag: str = "--device", what: str = "torch computes") -> None:
    """The one `--device` option (cpu default)."""
    parser.add_argument(flag, default=DEFAULT_DEVICE, choices=DEVICES,
                        help=f"where {what}: cpu (default), cuda (error without a GPU), auto (cuda if torch sees "
                             f"one)")


def pick_device(name: str = DEFAULT_DEVICE, local_rank: int = 0):
    """cpu -> the CPU; cuda -> GPU `local_rank` (modulo the GPUs seen) or UserError; auto -> cuda if seen.
    Returns a torch.device."""
    import torch
    if name not in DEVICES:
        raise UserError(f"--device {name}: choose one of {', '.join(DEVICES)}")
    if name == "cuda" and not torch.cuda.is_available():
        raise UserError("--device cuda: no CUDA GPU is visible to torch (use --device cpu, or auto)")
    if name == "cpu" or not torch.cuda.is_available():
        return torch.device("cpu")
    exact_fp32()
    return torch.device(f"cuda:{local_rank % max(1, torch.cuda.device_count())}")


def exact_fp32() -> None:
    """No TF32 on the GPU: fp32 matrix products and convolutions computed in fp32 (see the module docstring)."""
    import torch
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
