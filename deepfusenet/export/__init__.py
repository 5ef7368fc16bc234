"""ONNX export behind export.py: conversion, verification against Keras, int8/fp16 copies, metadata
from the run.
"""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "ExportOptions": "exporter",
        "run_export": "exporter",
        "VerificationError": "exporter",
        "keras_to_onnx": "onnx_export",
        "ConversionError": "onnx_export",
        "library_versions": "onnx_export",
        "quantize_int8": "quantize",
        "convert_fp16": "quantize",
        "info_from_run": "run_metadata",
        "segmenter_info_from_run": "run_metadata",
        "export_segmenter": "segmenter_export",
        "int8_decision": "segmenter_export",
    },
)
