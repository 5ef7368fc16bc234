"""The robot runtime: onnxruntime (or OpenVINO) + NumPy + OpenCV, never TensorFlow. ``python -m deepfusenet.runtime``."""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "VegetationRuntime": "vegetation_runtime",
        "open_runtime": "vegetation_runtime",
        "DenseRuntime": "dense_inference",
        "process_frames": "vegetation_runtime",
        "frame_pairs": "vegetation_runtime",
        "Unwrapper": "vegetation_runtime",
        "to_model_input": "vegetation_runtime",
        "ModelInfo": "onnx_metadata",
        "read_metadata": "onnx_metadata",
        "load_session": "onnx_metadata",
        "open_engine": "engines",
        "resolve_engine": "engines",
        "EngineReport": "engines",
        "probability_map": "windowed_inference",
        "window_origins": "windows",
        "extract_windows": "windows",
        "pool_to_pixels": "windows",
    },
)
