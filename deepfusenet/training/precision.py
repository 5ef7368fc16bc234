"""``--precision``: the compute precision of the patch stages, ``fp32``, ``bf16`` or ``auto``.

``auto`` is ``bf16`` (Keras ``mixed_bfloat16``) where the CPU has native bfloat16 matrix units
(Intel AMX, the ``amx_bf16`` flag of ``/proc/cpuinfo``), where ``tests/bench/bench_training.py``
measured the conv base ~7.8x and the training step ~8x faster than fp32, and ``fp32``
everywhere else (CPUs without AMX, where bfloat16 is emulated and slower, and machines whose
``/proc/cpuinfo`` cannot be read). :func:`resolve_precision` decides once per run; ``run.json``
records the outcome (``precision``) beside the request (``precision_requested``).
"""

from __future__ import annotations

from pathlib import Path

from deepfusenet.runtime.hardware import NATIVE_BF16_FLAG, read_cpu

PRECISIONS = ("fp32", "bf16")
REQUESTS = ("auto", *PRECISIONS)
__all__ = ["NATIVE_BF16_FLAG", "PRECISIONS", "REQUESTS", "has_native_bf16", "resolve_precision"]


def has_native_bf16(cpuinfo: str | Path | None = None) -> bool:
    """True when ``cpuinfo`` (default: :func:`deepfusenet.runtime.hardware.cpuinfo_path`, Linux
    ``/proc/cpuinfo``) lists the ``amx_bf16`` flag.

    Examples
    --------
    >>> import tempfile, os
    >>> with tempfile.NamedTemporaryFile("w", suffix=".txt", delete=False) as file:
    ...     _ = file.write("flags\\t\\t: fpu avx512f amx_tile amx_bf16\\n")
    >>> has_native_bf16(file.name), os.remove(file.name)
    (True, None)
    """
    return read_cpu(cpuinfo).native_bf16


def resolve_precision(requested: str, cpuinfo: str | Path | None = None) -> str:
    """``fp32`` or ``bf16`` for a ``--precision`` value (``auto`` decided by the CPU).

    Raises
    ------
    ValueError
        ``requested`` is not one of :data:`REQUESTS`.
    """
    if requested not in REQUESTS:
        raise ValueError(f"--precision {requested!r}: expected one of {REQUESTS}")
    if requested != "auto":
        return requested
    return "bf16" if has_native_bf16(cpuinfo) else "fp32"
