"""Importing pyrealsense2, for the D455 driver (drivers/realsense.py) and the simulated D455 (mock/sim_camera.py)
alike.

Why lazily and through here: pyrealsense2 has wheels for x86_64 Linux and Windows only, so nothing imports it
at module load (the rest of the rig, and the simulated camera's direct backend, run without it); and its wheel
links against a system libusb that a minimal image may lack, which libusb-package's copy fixes when it is
preloaded before the import. Every failure is a CameraError that says what to install.
"""
from __future__ import annotations

import ctypes
import glob
import os

from drivers.errors import CameraError

COLOR_SENSOR_NAME = "RGB Camera"        # the D4xx colour sensor's name as librealsense reports it
_rs = None


def load_pyrealsense2():
    """Import pyrealsense2 once; on a missing libusb, preload libusb-package's library and retry."""
    global _rs
    if _rs is not None:
        return _rs
    try:
        import pyrealsense2 as rs
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise CameraError(f"pyrealsense2 is not importable ({exc}); install it with `pip install "
                              "pyrealsense2` (wheels exist for x86_64 Linux and Windows only)") from None
        _preload_libusb(exc)
        try:
            import pyrealsense2 as rs
        except ImportError as exc2:
            raise CameraError(f"pyrealsense2 still fails after preloading libusb ({exc2}); install "
                              "libusb-1.0-0 (apt) or libusb-package (pip)") from None
    _rs = rs
    return rs


def _preload_libusb(original: ImportError) -> None:
    try:
        import libusb_package
    except ImportError:
        raise CameraError(f"pyrealsense2 needs libusb ({original}); run `apt-get install -y libusb-1.0-0` or "
                          "`pip install libusb-package`") from None
    candidates = []
    get_path = getattr(libusb_package, "get_library_path", None)
    if get_path is not None:
        path = get_path()
        if path:
            candidates.append(str(path))
    candidates += glob.glob(os.path.join(os.path.dirname(libusb_package.__file__), "libusb-1.0*.so*"))
    for path in candidates:
        try:
            ctypes.CDLL(path, mode=ctypes.RTLD_GLOBAL)
            return
        except OSError:
            continue
    raise CameraError(f"pyrealsense2 needs libusb ({original}) and libusb-package holds no loadable "
                      "libusb-1.0.so; run `apt-get install -y libusb-1.0-0`")


def sdk_version() -> str:
    rs = load_pyrealsense2()
    return f"pyrealsense2 {getattr(rs, '__version__', '?')}"
