"""Full-frame experiments: window patches from scene folders, window-classifier masks, the Table 24
comparison against the indices and TRF, the CWFID experiment.
"""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "build_patches": "scene_patches",
        "parse_split_spec": "scene_patches",
        "load_classifier": "scene_masks",
        "mask_scenes": "scene_masks",
        "vegetation_probability_map": "scene_masks",
        "scene_probability_map": "scene_masks",
        "compare_scenes": "compare",
        "format_table": "compare",
    },
)
