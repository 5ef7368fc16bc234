"""The ground floor: reading frames, thermal normalisation, atomic writes, scenes, O-D unwrapping,
vegetation indices, thermal regions, the genetic threshold search, TRF fusion, pixel metrics and
visual-thermal registration. NumPy/OpenCV only: nothing here imports TensorFlow or the packages
above it (calibration, plants18, deepfusenet).

CLIs: ``python -m preprocessing --help`` (index and TRF masks with metrics) and
``python -m preprocessing.register --help`` (registration).
"""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "write_bytes_atomic": "atomic_io",
        "write_json_atomic": "atomic_io",
        "write_text_atomic": "atomic_io",
        "atomic_path": "atomic_io",
        "read_visual": "image_io",
        "read_thermal": "image_io",
        "normalise_thermal": "image_io",
        "read_mask_ids": "image_io",
        "images_by_stem": "image_io",
        "save_figure": "figures",
        "Scene": "scene_io",
        "discover_scenes": "scene_io",
        "pair_scene_folders": "scene_io",
        "load_scene": "scene_io",
        "write_png": "scene_io",
        "staged_folder": "scene_io",
        "overlay": "scene_io",
        "unwrap": "omni",
        "unwrap_maps": "omni",
        "rewrap": "omni",
        "geometry_from_calibration": "omni",
        "ndvi": "indices",
        "mndvi": "indices",
        "dvi": "indices",
        "pvi": "indices",
        "blue_ndvi": "indices",
        "threshold_otsu": "thermal",
        "threshold_multiotsu": "thermal",
        "threshold_triangle": "thermal",
        "night_band": "thermal",
        "vegetation_band": "thermal",
        "region_grow": "thermal",
        "thermal_region": "thermal",
        "genetic_thresholds": "genetic",
        "genetic_clusters_thesis": "genetic",
        "ir_region_thesis": "intensity_region",
        "colour_selection": "trf_thesis",
        "trf_thesis_details": "trf_thesis",
        "trf_details": "trf",
        "trf_mask": "trf",
        "fuse_masks": "trf",
        "pooled_metrics": "metrics",
        "per_image_metrics": "metrics",
        "thesis_measures": "metrics",
        "roc_curve": "metrics",
        "register_pair": "registration",
        "read_registration": "registration_file",
        "warp_thermal": "registration_file",
        "combine_registrations": "rig_registration",
    },
)
