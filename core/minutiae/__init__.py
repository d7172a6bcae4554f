"""Minutiae: the open extractor (segmentation to false-minutia removal), MCC and matching.

Pick an extractor by name with :func:`get_extractor`; build cylinders with :func:`build_template`
and compare with :func:`match` (score and spectral correspondences).
"""
from core.minutiae.extractor import (ExtractionParams, ExtractionResult, MinutiaeExtractor,
                                     PARAMS_BY_MODALITY, available_extractors, get_extractor,
                                     register_extractor)
from core.minutiae.match import MatchParams, MatchResult, match
from core.minutiae.mcc import MCCParams, MCCTemplate, build_template

__all__ = ["ExtractionParams", "ExtractionResult", "MCCParams", "MCCTemplate", "MatchParams",
           "MatchResult", "MinutiaeExtractor", "PARAMS_BY_MODALITY", "available_extractors",
           "build_template", "get_extractor", "match", "register_extractor"]
