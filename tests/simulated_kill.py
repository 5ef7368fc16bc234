"""A simulated kill in the middle of a training run: one fit stops after its first epoch."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from deepfusenet.training import checkpointing


class Interrupted(Exception):
    """Raised by :func:`interrupted_after_first_epoch` in place of a kill."""


@contextmanager
def interrupted_after_first_epoch(fit_name: str) -> Iterator[None]:
    """Within the block, the fit ``fit_name`` raises :class:`Interrupted` right after its first
    epoch has been checkpointed, as a kill at that moment would leave the run folder."""
    original = checkpointing.EpochCheckpoint.on_epoch_end

    def die_after_first_epoch(self, epoch, logs=None):
        original(self, epoch, logs)
        if self.name == fit_name and epoch == 0:
            raise Interrupted(f"simulated kill after the first {fit_name} epoch")

    checkpointing.EpochCheckpoint.on_epoch_end = die_after_first_epoch
    try:
        yield
    finally:
        checkpointing.EpochCheckpoint.on_epoch_end = original
