"""--strategy: refusals, a real two-worker MultiWorkerMirroredStrategy fit on localhost, and
MirroredStrategy over two logical CPU devices against the single-device run (fp32 and bf16)."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from deepfusenet.training.strategy import is_chief, make_strategy

REPO = Path(__file__).resolve().parents[3]

WORKER = """
import json, sys
import numpy as np
import keras
from deepfusenet.training.strategy import make_strategy
from deepfusenet.models.bottleneck import build_top_model, compile_top_model
strategy = make_strategy("multiworker")
keras.utils.set_random_seed(0)
rng = np.random.default_rng(0)
x = rng.normal(size=(32, 2, 2, 8)).astype("float32"); y = (x.mean(axis=(1, 2, 3)) > 0).astype("int32")
with strategy.scope():
    model = compile_top_model(build_top_model((2, 2, 8), 2, "visual"), learning_rate=1e-2)
    history = model.fit(x, y, batch_size=8, epochs=3, verbose=0)
print("RESULT " + json.dumps({"replicas": strategy.num_replicas_in_sync,
      "loss": history.history["loss"],
      "weights": float(sum(np.abs(w).sum() for w in model.get_weights()))}))
"""


# TF logical devices must be configured before TensorFlow initialises: its own process.
TWO_CPUS = """
import json
import tensorflow as tf
cpu = tf.config.list_physical_devices("CPU")[0]
tf.config.set_logical_device_configuration(cpu, [tf.config.LogicalDeviceConfiguration()] * 2)
import keras
import numpy as np
from deepfusenet.models.bottleneck import build_top_model
from deepfusenet.models.finetune import compile_trainer
from deepfusenet.training.strategy import make_strategy
from deepfusenet.training.trainer import configure_precision
rng = np.random.default_rng(0)
x = rng.normal(size=(32, 2, 2, 8)).astype("float32"); y = (x.mean(axis=(1, 2, 3)) > 0).astype("int32")
mirrored = make_strategy("mirrored")
ids = mirrored.run(lambda: tf.identity(tf.distribute.get_replica_context().replica_id_in_sync_group))
devices = [value.device for value in mirrored.experimental_local_results(ids)]
def train(strategy, initial):
    with strategy.scope():
        model = build_top_model((2, 2, 8), 2, "visual")
        model.get_layer("visual_dropout").rate = 0.0  # else each replica draws its own mask
        compile_trainer(model, learning_rate=0.05)  # SGD: linear in the all-reduced gradient
    model.set_weights(initial)
    history = model.fit(x, y, batch_size=16, epochs=4, shuffle=False, verbose=0)
    return history.history["loss"], model.get_weights()
results = {}
for precision in ("fp32", "bf16"):
    configure_precision(precision)
    keras.utils.set_random_seed(0)
    initial = build_top_model((2, 2, 8), 2, "visual").get_weights()
    single_loss, single = train(make_strategy("default"), initial)
    mirrored_loss, mirror = train(mirrored, initial)
    results[precision] = {
        "single_loss": single_loss, "mirrored_loss": mirrored_loss,
        "weight_diff": max(float(np.abs(a - b).max()) for a, b in zip(single, mirror)),
        "weight_change": max(float(np.abs(a - b).max()) for a, b in zip(single, initial)),
    }
print("RESULT " + json.dumps({"replicas": mirrored.num_replicas_in_sync, "devices": devices,
      "results": results}))
"""


def result_of(script: str, timeout: float = 240.0) -> dict:
    """Run ``script`` in a fresh interpreter and parse its ``RESULT {json}`` line."""
    env = dict(os.environ, TF_CPP_MIN_LOG_LEVEL="2", PYTHONPATH=str(REPO))
    completed = subprocess.run(
        [sys.executable, "-c", script],
        env=env,
        cwd=REPO,
        text=True,
        capture_output=True,
        timeout=timeout,
    )
    output = completed.stdout + completed.stderr
    assert completed.returncode == 0, output[-3000:]
    line = next(line for line in output.splitlines() if line.startswith("RESULT "))
    return json.loads(line[len("RESULT ") :])


def free_ports(count: int) -> list[int]:
    sockets = [socket.socket() for _ in range(count)]
    for s in sockets:
        s.bind(("127.0.0.1", 0))
    ports = [s.getsockname()[1] for s in sockets]
    for s in sockets:
        s.close()
    return ports


@pytest.mark.slow
def test_two_workers_on_localhost_train_in_sync():
    ports = free_ports(2)
    cluster = {"worker": [f"127.0.0.1:{port}" for port in ports]}
    workers = []
    for index in range(2):
        env = dict(
            os.environ,
            TF_CONFIG=json.dumps({"cluster": cluster, "task": {"type": "worker", "index": index}}),
            TF_CPP_MIN_LOG_LEVEL="2",
            PYTHONPATH=str(REPO),
        )
        workers.append(
            subprocess.Popen(
                [sys.executable, "-c", WORKER],
                env=env,
                cwd=REPO,
                text=True,
                stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT,
            )  # fmt: skip
        )
    results = []
    for worker in workers:
        try:
            output, _ = worker.communicate(timeout=240)
        except subprocess.TimeoutExpired:
            for other in workers:
                other.kill()
            raise
        assert worker.returncode == 0, output[-3000:]
        line = next(line for line in output.splitlines() if line.startswith("RESULT "))
        results.append(json.loads(line[len("RESULT ") :]))
    assert all(r["replicas"] == 2 for r in results)
    # gradients were all-reduced: both workers end with the same weights and losses
    assert results[0]["weights"] == pytest.approx(results[1]["weights"], rel=1e-6)
    assert results[0]["loss"] == pytest.approx(results[1]["loss"], rel=1e-6)
    assert results[0]["loss"][-1] < results[0]["loss"][0]


@pytest.mark.slow
def test_mirrored_on_two_logical_cpus_equals_the_single_device_run():
    result = result_of(TWO_CPUS)
    assert result["replicas"] == 2
    assert [device.rsplit("/", 1)[-1] for device in result["devices"]] == [
        "device:CPU:0",
        "device:CPU:1",
    ]  # one replica ran on each logical CPU
    # Same global batch of 16 (8 per replica): the all-reduced gradient is the full batch's, so
    # the weights match the one-device run; a summed instead of averaged gradient (2x) would move
    # them by ~weight_change (0.04). Tolerances: fp32 rounding, bf16's 8-bit mantissa (measured
    # 2e-8 and 7e-5).
    for precision, tolerance in (("fp32", 1e-6), ("bf16", 1e-3)):
        run = result["results"][precision]
        assert run["weight_change"] > 0.01, run
        assert run["weight_diff"] < tolerance, (precision, run)
        assert run["mirrored_loss"] == pytest.approx(run["single_loss"], rel=10 * tolerance)
        assert run["mirrored_loss"][-1] < 0.6 * run["mirrored_loss"][0], run


def test_refusals(monkeypatch):
    with pytest.raises(ValueError, match="expected one of"):
        make_strategy("tpu")
    monkeypatch.delenv("TF_CONFIG", raising=False)
    with pytest.raises(ValueError, match="needs the TF_CONFIG"):
        make_strategy("multiworker")
    monkeypatch.setenv("TF_CONFIG", "{not json")
    with pytest.raises(ValueError, match="not a valid cluster"):
        make_strategy("multiworker")


def test_is_chief(monkeypatch):
    monkeypatch.delenv("TF_CONFIG", raising=False)
    assert is_chief()
    cluster = {"worker": ["a:1", "b:2"]}
    monkeypatch.setenv(
        "TF_CONFIG", json.dumps({"cluster": cluster, "task": {"type": "worker", "index": 1}})
    )
    assert not is_chief()
    monkeypatch.setenv(
        "TF_CONFIG", json.dumps({"cluster": cluster, "task": {"type": "worker", "index": 0}})
    )
    assert is_chief()
