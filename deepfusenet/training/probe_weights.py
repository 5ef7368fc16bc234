"""The fitted linear probe as data: what a bottleneck head needs to start as the probe.

:mod:`deepfusenet.training.linear_probe` fits a logistic regression on pooled, standardised
features and keeps only its scores in ``metrics.json``. :class:`ProbeWeights` is the fitted map
itself, ``logits = ((pooled - mean) / std) @ coef.T + intercept``, one row per class of the run
(K rows, also for a two-class probe, whose single scikit-learn row becomes two), saved beside
the metrics in ``RUN/linear_probe.npz`` (:func:`save_probe_weights`) so that a resumed run
starts its heads from the very coefficients the interrupted one fitted.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from preprocessing.atomic_io import atomic_path

#: ``RUN/<this>``: the fitted probes' coefficients (:func:`save_probe_weights`)
PROBE_WEIGHTS_FILE = "linear_probe.npz"
#: logit of a class the probe never saw in training (scikit-learn gives it probability 0)
ABSENT_CLASS_LOGIT = -50.0
_FIELDS = ("mean", "std", "coef", "intercept")


@dataclass(frozen=True)
class ProbeWeights:
    """A fitted probe: ``logits = ((pooled - mean) / std) @ coef.T + intercept``.

    Attributes
    ----------
    mean, std : (D,) float64, the training split's standardiser of the pooled features
    coef : (K, D) float64, one row per class of the run
    intercept : (K,) float64; softmax of the logits = the probe's ``predict_proba``
    """

    mean: np.ndarray
    std: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray

    @classmethod
    def from_model(cls, model, mean: np.ndarray, std: np.ndarray, n_classes: int) -> ProbeWeights:
        """The weights of a fitted scikit-learn ``LogisticRegression`` over ``n_classes`` classes.

        A two-class fit holds one row ``w`` (the logit of ``classes_[1]`` against
        ``classes_[0]``): it becomes ``-w/2`` and ``+w/2``, whose softmax is the same sigmoid.
        Classes absent from training get a zero row and :data:`ABSENT_CLASS_LOGIT`.
        """
        coef = np.zeros((n_classes, len(mean)))
        intercept = np.full(n_classes, ABSENT_CLASS_LOGIT)
        present = np.asarray(model.classes_, dtype=np.int64)
        rows, bias = np.asarray(model.coef_, float), np.asarray(model.intercept_, float)
        if len(present) == 2 and len(rows) == 1:
            rows, bias = np.vstack([-rows / 2, rows / 2]), np.concatenate([-bias / 2, bias / 2])
        coef[present], intercept[present] = rows, bias
        return cls(np.asarray(mean, float), np.asarray(std, float), coef, intercept)

    def logits(self, pooled: np.ndarray) -> np.ndarray:
        """(N, D) pooled features -> (N, K) logits."""
        return ((np.asarray(pooled, float) - self.mean) / self.std) @ self.coef.T + self.intercept

    def probabilities(self, pooled: np.ndarray) -> np.ndarray:
        """(N, D) pooled features -> (N, K) softmax of :meth:`logits`."""
        logits = self.logits(pooled)
        exp = np.exp(logits - logits.max(axis=1, keepdims=True))
        return exp / exp.sum(axis=1, keepdims=True)


def save_probe_weights(path: str | Path, weights: Mapping[str, ProbeWeights]) -> Path:
    """Write ``{probe: ProbeWeights}`` to ``path`` (``.npz``) atomically."""
    arrays = {
        f"{probe}/{name}": getattr(fitted, name)
        for probe, fitted in weights.items()
        for name in _FIELDS
    }
    with atomic_path(path) as temporary:
        with open(temporary, "wb") as stream:
            np.savez(stream, **arrays)
    return Path(path)


def load_probe_weights(path: str | Path) -> dict[str, ProbeWeights]:
    """``{probe: ProbeWeights}`` read from :func:`save_probe_weights`' file.

    Raises
    ------
    ValueError
        ``path`` is missing or does not hold whole probes (the message names it).
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: no fitted linear probe weights; fit the linear probe first")
    with np.load(path) as stored:
        probes = sorted({key.split("/", 1)[0] for key in stored.files})
        try:
            return {
                probe: ProbeWeights(*(np.array(stored[f"{probe}/{name}"]) for name in _FIELDS))
                for probe in probes
            }
        except KeyError as error:
            raise ValueError(f"{path}: incomplete linear probe weights ({error})") from None
