"""Drop TensorFlow's one known false error line from the console; every other line passes.

With deterministic ops (train.py's default, ``tf.config.experimental.enable_op_determinism``)
tf.data's ``make_deterministic`` graph rewrite turns the parallel map of Keras' array adapter
(``fit`` / ``predict`` on NumPy arrays with a last, partial batch) into a sequential
``MapDataset``. TensorFlow 2.21's rewrite copies the parallel map's ``use_unbounded_threadpool``
attribute, which ``MapDataset`` does not have, and the runtime then logs, from C++ at ERROR level::

    E0000 ... node_def_util.cc:682] NodeDef mentions attribute use_unbounded_threadpool which is
    not in the op definition: Op<name=MapDataset ...> ... Unknown attributes will be ignored.

The attribute is ignored and nothing goes wrong: it is TensorFlow's own graph talking to itself,
not a cache or graph from another version, and no option of the kit's pipeline causes it.
TensorFlow filters its C++ log only by severity, so :func:`dropping_known_tf_noise` filters the
process's standard error (file descriptor 2) line by line and drops exactly the lines matched by
:data:`KNOWN_FALSE_ERRORS`; every other line, TensorFlow's real errors included, is passed on.
"""

from __future__ import annotations

import os
import re
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager

KNOWN_FALSE_ERRORS = (
    re.compile(
        rb"node_def_util\.cc:\d+\] NodeDef mentions attribute use_unbounded_threadpool which is "
        rb"not in the op definition: Op<name=MapDataset;"
    ),
)


def is_known_false_error(line: bytes) -> bool:
    """Whether a standard-error line is one of :data:`KNOWN_FALSE_ERRORS`."""
    return any(pattern.search(line) for pattern in KNOWN_FALSE_ERRORS)


def _forward(read_fd: int, write_fd: int) -> None:
    pending = b""
    while chunk := os.read(read_fd, 65536):
        pending += chunk
        *lines, pending = pending.split(b"\n")
        kept = b"".join(line + b"\n" for line in lines if not is_known_false_error(line))
        if kept:
            os.write(write_fd, kept)
    if pending and not is_known_false_error(pending):
        os.write(write_fd, pending)
    os.close(read_fd)


@contextmanager
def dropping_known_tf_noise() -> Iterator[None]:
    """Within the block, file descriptor 2 goes through a filter (see the module docstring).

    On leaving, descriptor 2 is restored and everything written to it has been passed on.
    """
    sys.stderr.flush()
    saved = os.dup(2)
    read_fd, write_fd = os.pipe()
    os.dup2(write_fd, 2)
    os.close(write_fd)
    forwarder = threading.Thread(target=_forward, args=(read_fd, saved), daemon=True)
    forwarder.start()
    try:
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)  # closes the pipe's write end: the forwarder drains it and ends
        forwarder.join(timeout=10)
        os.close(saved)
