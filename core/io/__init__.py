"""File I/O for the core types: point clouds (PLY, STL, OBJ, XYZ, MAT) and finger images.

Readers raise typed errors from :mod:`core.errors` naming the file; writers are atomic.
"""
from __future__ import annotations

from core.io.image_io import encode_image, read_image, read_image_array, write_image
from core.io.pointcloud_io import (
    POINT_CLOUD_FORMATS,
    parse_point_cloud,
    ply_bytes,
    read_point_cloud,
    write_ply,
)

__all__ = [
    "POINT_CLOUD_FORMATS",
    "encode_image",
    "parse_point_cloud",
    "ply_bytes",
    "read_image",
    "read_image_array",
    "read_point_cloud",
    "write_image",
    "write_ply",
]
