"""Import Open3D even on machines without the system libusb-1.0 it links against.

Open3D's wheel needs ``libusb-1.0.so.0``; when the OS lacks it we preload the copy shipped by
the ``libusb-package`` wheel (see docs/install.md). Use ``from core.open3d_loader import o3d``.
"""
from __future__ import annotations

import ctypes


def _load():
    try:
        import open3d  # noqa: F401
        return open3d
    except ImportError as exc:
        if "libusb" not in str(exc):
            raise
        import libusb_package

        path = libusb_package.get_library_path()
        if path is None:
            raise ImportError("Open3D needs libusb-1.0: install the OS package libusb-1.0-0 or the "
                              "pip package libusb-package") from exc
        ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
        import open3d
        return open3d


o3d = _load()
