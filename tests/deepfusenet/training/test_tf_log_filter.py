"""The console filter drops TensorFlow's one false error line and passes every other line."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from deepfusenet.training.tf_log_filter import is_known_false_error

FALSE_ERROR = (
    b"E0000 00:00:1797300014.972916   24501 node_def_util.cc:682] NodeDef mentions attribute "
    b"use_unbounded_threadpool which is not in the op definition: Op<name=MapDataset; "
    b"signature=input_dataset:variant -> handle:variant> This may be expected ..."
)


def test_only_the_known_line_is_recognised():
    assert is_known_false_error(FALSE_ERROR)
    for other in (
        b"E0000 00:00:1.0 1 node_def_util.cc:682] NodeDef mentions attribute foo which is not "
        b"in the op definition: Op<name=MapDataset;",
        b"E0000 00:00:1.0 1 op_kernel.cc:1] OOM when allocating tensor",
        b"error: --weights imagenet: cannot be downloaded",
    ):
        assert not is_known_false_error(other)


def test_real_tensorflow_error_is_dropped_and_other_lines_kept(tmp_path):
    """TF's own C++ logging of the line (deterministic ops + a partial batch) in a subprocess."""
    script = tmp_path / "probe.py"
    script.write_text(
        "import os, sys\n"
        "os.environ['TF_CPP_MIN_LOG_LEVEL'] = '0'\n"
        "import keras, numpy as np, tensorflow as tf\n"
        "from deepfusenet.training.tf_log_filter import dropping_known_tf_noise\n"
        "tf.config.experimental.enable_op_determinism()\n"
        "model = keras.Sequential([keras.Input((4,)), keras.layers.Dense(2)])\n"
        "x = np.zeros((5, 4), 'float32')\n"
        "if sys.argv[1] == 'filtered':\n"
        "    with dropping_known_tf_noise():\n"
        "        model.predict(x, batch_size=4, verbose=0)\n"
        "        print('kept line', file=sys.stderr)\n"
        "else:\n"
        "    model.predict(x, batch_size=4, verbose=0)\n"
        "print('after the block', file=sys.stderr)\n"
    )
    errors = {}
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[3])}
    for mode in ("plain", "filtered"):
        done = subprocess.run(
            [sys.executable, str(script), mode],
            capture_output=True,
            timeout=300,
            check=True,
            env=env,
        )
        errors[mode] = done.stderr
    assert b"use_unbounded_threadpool" in errors["plain"]  # the control: TF does print it
    assert b"use_unbounded_threadpool" not in errors["filtered"]
    assert b"kept line\n" in errors["filtered"] and b"after the block\n" in errors["filtered"]
