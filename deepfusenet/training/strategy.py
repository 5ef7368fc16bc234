"""``--strategy``: the ``tf.distribute`` strategy models are built and trained under.

- ``default``: ``tf.distribute.get_strategy()`` (one device, no distribution);
- ``mirrored``: ``MirroredStrategy`` over the local GPUs (one replica on a CPU-only machine);
- ``multiworker``: ``MultiWorkerMirroredStrategy``; the cluster comes from the ``TF_CONFIG``
  environment variable, e.g. for worker 0 of two on one machine::

      TF_CONFIG='{"cluster": {"worker": ["127.0.0.1:12345", "127.0.0.1:12346"]},
                  "task": {"type": "worker", "index": 0}}'

  Every worker runs the same ``train.py`` command; worker 0 is the chief. Give each worker its own
  ``--out`` (all write the same models; the chief's folder is the one to keep).

Keras 3.15's ``fit`` does not run under ``MultiWorkerMirroredStrategy`` as released
(keras-team/keras#20585): its symbolic build reduces a per-replica *input batch* with
``strategy.reduce`` and its log reduction asks for ``axis=0`` on scalar losses, both of which fail
("Attempt to convert a value (PerReplica ...)", "Invalid reduction dimension 0"). Creating the
multi-worker strategy applies :func:`patch_keras_for_multiworker`, which replaces exactly those two
steps (the build takes the local replica's batch, which only fixes shapes; scalar logs are averaged
with ``axis=None``). Gradients are still all-reduced by the strategy as usual.
"""

from __future__ import annotations

import json
import os

STRATEGIES = ("default", "mirrored", "multiworker")


def make_strategy(name: str):
    """Create the strategy ``name`` (see module docstring).

    Raises
    ------
    ValueError
        Unknown name, or ``multiworker`` without a usable ``TF_CONFIG``.
    """
    import tensorflow as tf

    if name not in STRATEGIES:
        raise ValueError(f"--strategy {name!r}: expected one of {STRATEGIES}")
    if name == "default":
        return tf.distribute.get_strategy()
    if name == "mirrored":
        return tf.distribute.MirroredStrategy()
    text = os.environ.get("TF_CONFIG")
    if not text:
        raise ValueError(
            "--strategy multiworker needs the TF_CONFIG environment variable describing the "
            'cluster, e.g. {"cluster": {"worker": ["host1:port", "host2:port"]}, '
            '"task": {"type": "worker", "index": 0}}'
        )
    try:
        config = json.loads(text)
        workers = config["cluster"]["worker"]
        config["task"]["index"]
    except (ValueError, KeyError, TypeError) as error:
        raise ValueError(
            f"TF_CONFIG is not a valid cluster description ({error}): {text}"
        ) from error
    if not workers:
        raise ValueError("TF_CONFIG lists no workers")
    strategy = tf.distribute.MultiWorkerMirroredStrategy()
    patch_keras_for_multiworker()
    return strategy


def patch_keras_for_multiworker() -> None:
    """Make Keras 3.15 ``fit`` work under ``MultiWorkerMirroredStrategy`` (module docstring).

    Idempotent; touches only ``keras.src.backend.tensorflow.trainer``.
    """
    import tensorflow as tf
    from keras.src import tree
    from keras.src.backend.tensorflow import trainer

    if getattr(trainer, "_deepfusenet_multiworker_patch", False):
        return
    original_reduce = trainer.reduce_per_replica

    def local_value(value):
        if isinstance(value, tf.distribute.DistributedValues):
            return tf.distribute.get_strategy().experimental_local_results(value)[0]
        return value

    def maybe_symbolic_build(self, iterator=None, data_batch=None):
        if self._distribute_strategy is None:
            return
        if iterator is not None:
            for _, _, batches in iterator:
                with self.distribute_strategy.scope():
                    data_batch = tree.map_structure(local_value, next(batches))
                break
        with self.distribute_strategy.scope():
            self._symbolic_build(data_batch=data_batch)

    def reduce_per_replica(values, strategy, reduction):
        multiworker = trainer._collective_all_reduce_multi_worker(strategy)
        if not (multiworker and reduction in ("auto", "mean")):
            return original_reduce(values, strategy, reduction)

        def mean(value):
            if not isinstance(value, tf.distribute.DistributedValues):
                return value
            rank = strategy.experimental_local_results(value)[0].shape.rank
            return strategy.reduce("MEAN", value, axis=0 if rank else None)

        return tree.map_structure(mean, values)

    trainer.TensorFlowTrainer._maybe_symbolic_build = maybe_symbolic_build
    trainer.reduce_per_replica = reduce_per_replica
    trainer._deepfusenet_multiworker_patch = True


def is_chief() -> bool:
    """True for a run without TF_CONFIG, the ``chief`` task, or worker 0 of a chief-less cluster."""
    text = os.environ.get("TF_CONFIG")
    if not text:
        return True
    config = json.loads(text)
    task = config.get("task", {})
    if task.get("type") == "chief":
        return True
    has_chief = bool(config.get("cluster", {}).get("chief"))
    return (
        not has_chief and task.get("type", "worker") == "worker" and int(task.get("index", 0)) == 0
    )
