"""Keras model builders: the conv-base backbone, the bottleneck head, the sparse autoencoder
and SAFE-CNN, the fine-tuned stream, the DeepFuseNet fusion model; saving and loading them.
"""

from preprocessing.lazy_exports import lazy_exports

__all__, __getattr__ = lazy_exports(
    __name__,
    {
        "build_conv_base": "backbone",
        "caffe_preprocess_layer": "backbone",
        "BackboneSpec": "backbone",
        "WeightsUnavailableError": "backbone",
        "build_top_model": "bottleneck",
        "build_feature_extractor": "bottleneck",
        "compute_features": "bottleneck",
        "Head": "bottleneck",
        "build_autoencoder": "autoencoder",
        "build_safe_cnn": "autoencoder",
        "encoder_from_autoencoder": "autoencoder",
        "KLSparsity": "sparsity",
        "kl_sparsity_penalty": "sparsity",
        "build_stream_model": "finetune",
        "build_trainer": "finetune",
        "conv_base_of": "finetune",
        "build_fusion_head": "fusion",
        "build_deepfusenet": "fusion",
        "load_model": "model_io",
        "save_model": "model_io",
    },
)
