"""--strategy: refusals, and a real two-worker MultiWorkerMirroredStrategy fit on localhost."""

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
