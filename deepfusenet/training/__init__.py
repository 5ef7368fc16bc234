"""Training: the staged trainer behind train.py, resumable fitting, distribution strategies, the run
folder and its run.json contract, feature caches, evaluation and plots.
"""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "TrainConfig": "trainer",
        "run_training": "trainer",
        "RunError": "trainer",
        "configure_precision": "trainer",
        "fit_resumable": "checkpointing",
        "make_strategy": "strategy",
        "RunFolder": "run_folder",
        "RunInfo": "run_info",
        "RunInfoError": "run_info",
        "FeatureCache": "feature_cache",
        "evaluate_probabilities": "evaluation",
        "plot_training_curves": "plots",
        "plot_confusion": "plots",
    },
)
