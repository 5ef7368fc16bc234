"""The plants18 patch-pair data: discovery and checks, the tf.data pipeline, the paired augmentation."""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "discover": "dataset",
        "scan": "dataset",
        "fingerprint": "dataset",
        "Pair": "dataset",
        "PairedDataset": "dataset",
        "DatasetError": "dataset",
        "make_paired_dataset": "pipeline",
        "load_pair": "pipeline",
        "load_pair_arrays": "pipeline",
        "AugmentParams": "augment",
        "augment_pair": "augment",
    },
)
