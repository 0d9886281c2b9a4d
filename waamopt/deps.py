"""Fixes for the third-party libraries that break on a fresh machine, each in one place.

- open3d links against libusb-1.0, which minimal Linux images lack: the `libusb-package` wheel ships it,
  and it is preloaded before open3d is imported.
- cvxpy picks MOSEK by default (an unlicensed wheel arrives with drake): every solve names its solver.
"""

from __future__ import annotations

import ctypes
import functools

QP_SOLVER = "CLARABEL"   # accurate interior point, the reference
FAST_QP_SOLVER = "OSQP"  # first order, warm-startable


@functools.cache
def open3d():
    """Import open3d (with libusb preloaded where the system has none) and return the module."""
    try:
        import libusb_package

        library = libusb_package.get_library_path()
        if library is not None:
            ctypes.CDLL(str(library), mode=ctypes.RTLD_GLOBAL)
    except (ImportError, OSError):
        pass  # fall back to a system libusb
    import open3d as o3d

    return o3d
