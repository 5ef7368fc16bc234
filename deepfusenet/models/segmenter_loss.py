"""The dense segmenter's training loss: binary cross-entropy + soft Dice (:class:`BceDiceLoss`).

It lives beside the model (not in the training stage) so that
:func:`deepfusenet.models.model_io.load_model` can register it: a compiled segmenter checkpoint
(``segmenter_best.keras``, ``checkpoints/segmenter-epoch*.keras``) stores this loss by its
registered name ``deepfusenet>BceDiceLoss``.
"""

from __future__ import annotations

import keras
from keras import ops


@keras.saving.register_keras_serializable(package="deepfusenet")
class BceDiceLoss(keras.losses.Loss):
    """``bce + dice_weight * (1 - soft Dice)``; Dice pooled over the batch's pixels.

    ``y_true`` (B, H, W, 1) 0/1, ``y_pred`` (B, H, W, 1) probabilities.
    Soft Dice = (2 sum(p t) + 1) / (sum(p) + sum(t) + 1).
    """

    def __init__(self, dice_weight: float = 1.0, name: str = "bce_dice", **kwargs):
        super().__init__(name=name, **kwargs)
        self.dice_weight = float(dice_weight)

    def call(self, y_true, y_pred):
        y_true = ops.cast(y_true, "float32")
        y_pred = ops.cast(y_pred, "float32")
        bce = ops.mean(keras.losses.binary_crossentropy(y_true, y_pred))
        overlap = ops.sum(y_true * y_pred)
        dice = (2.0 * overlap + 1.0) / (ops.sum(y_true) + ops.sum(y_pred) + 1.0)
        # one number per batch; Keras' reduction over a scalar leaves it unchanged
        return bce + self.dice_weight * (1.0 - dice)

    def get_config(self):
        return {**super().get_config(), "dice_weight": self.dice_weight}
