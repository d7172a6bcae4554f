"""Minutiae: the open extractor (segmentation to false-minutia removal), MCC and matching.

Pick an extractor by name with :func:`get_extractor`; compare templates with :func:`match`.
"""
from core.minutiae.extractor import (ExtractionParams, ExtractionResult, MinutiaeExtractor,
                                     PARAMS_BY_MODALITY, available_extractors, get_extractor,
                                     register_extractor)

__all__ = ["ExtractionParams", "ExtractionResult", "MinutiaeExtractor", "PARAMS_BY_MODALITY",
           "available_extractors", "get_extractor", "register_extractor"]
