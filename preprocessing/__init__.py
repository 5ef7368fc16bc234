"""Index and region baselines: O-D unwrapping, MNDVI and other indices, thermal regions, the
genetic threshold search, TRF fusion and pixel metrics. NumPy/OpenCV only (no TensorFlow).

Modules: ``indices`` (NDVI, MNDVI, blue NDVI, DVI, PVI), ``thermal`` (histogram, Otsu,
three-level Otsu, triangle, vegetation band, day/night polarity, region growing), ``genetic``
(evolutionary search of cluster centres with the histogram cost), ``trf`` (MNDVI mask and the
TRF fusion of Table 14), ``metrics`` (pixel metrics, pooled and per image, ROC), ``scene_io``
(scene folders), ``plots`` (ROC, histograms), ``omni`` (unwrapping); CLI:
``python -m preprocessing --help``.
"""
