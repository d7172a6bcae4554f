"""Fusion of the left and right side scans of a finger into one cloud (paper: "3D Fingerprint Fusion").

``fuse(left, right)`` runs the steps of the modules below in order and returns a FusionResult.
"""
from core.fusion.acceptance import AcceptanceParams, FusionChecks
from core.fusion.fuse import DEFAULT_FUSION, FusionParams, FusionResult, fuse

__all__ = ["AcceptanceParams", "DEFAULT_FUSION", "FusionChecks", "FusionParams", "FusionResult", "fuse"]
