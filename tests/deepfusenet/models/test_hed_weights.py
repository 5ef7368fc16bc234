"""The shared HED VGG16 weights (../shared/weights) in the kit's VGG16 backbone: loaded as stored,
and features that respond to edges (HED was trained on BSDS500 edge maps) unlike random ones."""

from __future__ import annotations

import cv2
import h5py
import keras
import numpy as np
import pytest

from deepfusenet.models.backbone import build_conv_base, caffe_preprocess_layer
from deepfusenet.models.model_io import saved_layer
from preprocessing.image_io import read_visual

pytestmark = pytest.mark.shared

WEIGHTS = "weights/vgg16_hed_bsds500_notop.weights.h5"
IMAGE = "data/cwfid/images/001_image.png"
SIZE = 128
CONVS = [
    f"block{b}_conv{c + 1}" for b, n in ((1, 2), (2, 2), (3, 3), (4, 3), (5, 3)) for c in range(n)
]


@pytest.fixture(scope="module")
def hed_base(shared):
    return build_conv_base("vgg16", "visual", SIZE, weights=str(shared / WEIGHTS))


@pytest.fixture(scope="module")
def field_image(shared):
    """A CWFID field photograph at SIZE px, caffe-preprocessed as the kit's models do, and the
    Sobel gradient magnitude of its grey level."""
    image = cv2.resize(read_visual(shared / IMAGE), (SIZE, SIZE), interpolation=cv2.INTER_AREA)
    image = image.astype(np.float32)
    grey = image.mean(axis=2)
    gradient = np.hypot(cv2.Sobel(grey, cv2.CV_32F, 1, 0), cv2.Sobel(grey, cv2.CV_32F, 0, 1))
    return np.asarray(caffe_preprocess_layer("p")(image[None])), gradient


def edge_selectivity(base: keras.Model, pixels: np.ndarray, gradient: np.ndarray) -> float:
    """Mean |block1_conv2| activation on the 10 % strongest-gradient pixels over that on the
    50 % weakest: how much more the features say at edges than in flat regions."""
    probe = keras.Model(base.input, saved_layer(base, "block1_conv2").output)
    energy = np.abs(np.asarray(probe(pixels))[0]).mean(axis=2)
    edges = energy[gradient >= np.quantile(gradient, 0.9)].mean()
    flat = energy[gradient <= np.quantile(gradient, 0.5)].mean()
    return float(edges / flat)


def test_loaded_weights_are_the_files_arrays(hed_base, shared):
    with h5py.File(shared / WEIGHTS, "r") as stored:
        # Keras 3 stores the 13 convolutions in model order as conv2d, conv2d_1, ... conv2d_12
        arrays = [
            [stored[f"layers/{name}/vars/{i}"][()] for i in (0, 1)]
            for name in ["conv2d"] + [f"conv2d_{k}" for k in range(1, 13)]
        ]
    assert len(CONVS) == len(arrays) == 13
    for name, (kernel, bias) in zip(CONVS, arrays, strict=True):
        loaded_kernel, loaded_bias = saved_layer(hed_base, name).get_weights()
        np.testing.assert_array_equal(loaded_kernel, kernel, err_msg=name)
        np.testing.assert_array_equal(loaded_bias, bias, err_msg=name)
    assert sum(int(np.prod(w.shape)) for w in hed_base.weights) == 14_714_688  # README's count


def test_features_are_deterministic_and_not_degenerate(hed_base, field_image):
    pixels, _ = field_image
    first, second = np.asarray(hed_base(pixels)), np.asarray(hed_base(pixels))
    np.testing.assert_array_equal(first, second)
    assert first.shape == (1, SIZE // 32, SIZE // 32, 512)
    assert np.isfinite(first).all() and first.std() > 0
    assert (first.max(axis=(0, 1, 2)) > 0).mean() > 0.5  # most channels say something


def test_features_respond_to_edges_unlike_random_initialisation(hed_base, field_image):
    pixels, gradient = field_image
    keras.utils.set_random_seed(0)
    random_base = build_conv_base("vgg16", "visual", SIZE, weights="none")
    learnt = edge_selectivity(hed_base, pixels, gradient)
    random = edge_selectivity(random_base, pixels, gradient)
    # measured on CWFID 001-009: HED 1.6-2.0, random Glorot 1.1-1.3 (its filters answer intensity)
    assert learnt > 1.5, learnt
    assert learnt > 1.3 * random, (learnt, random)
