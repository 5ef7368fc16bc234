"""What this CPU can do fast: the feature flags that decide precision, engine and int8 scheme.

One reader of ``/proc/cpuinfo`` for the whole kit (training's ``--precision auto``, the runtime's
``--engine auto``, the export's int8 scheme, ``python -m deepfusenet.doctor``, the benches and
the ``hardware`` block of ``run.json`` / ``timing.json``).

The flags that matter (Linux ``/proc/cpuinfo`` names):

- ``avx2``, ``fma``: every x86-64 CPU a robot or CI runner has today; fp32 runs at full speed.
- ``avx512f``: 512-bit vectors.
- ``avx512_vnni`` / ``avx_vnni`` / ``amx_int8``: int8 dot products. Without one of them
  onnxruntime's (and OpenVINO's) u8 x s8 kernels add pairs of products in 16 bits and saturate on
  full-range (8-bit) weights; 7-bit weights (``reduce_range``) are safe there.
- ``avx512_bf16`` / ``amx_bf16``: bfloat16 arithmetic. Only AMX (``amx_bf16``) made Keras bf16
  training faster than fp32 here (~8x); without native bf16 it ran at 0.09x on an AVX2 EPYC.

``DEEPFUSENET_CPUINFO`` names another file to read instead of ``/proc/cpuinfo`` (tests and
subprocesses fake a CPU with it). TensorFlow-free, NumPy-free.
"""

from __future__ import annotations

import os
import platform
from dataclasses import dataclass
from pathlib import Path
from typing import Any

#: the environment variable naming a cpuinfo file to read instead of /proc/cpuinfo
CPUINFO_ENV = "DEEPFUSENET_CPUINFO"
CPUINFO = Path("/proc/cpuinfo")
#: flags reported by the doctor and in every hardware block, in this order
FLAGS_THAT_MATTER = (
    "avx2",
    "fma",
    "avx512f",
    "avx512_vnni",
    "avx_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
    "amx_int8",
)
#: any one of these gives int8 dot products without 16-bit saturation
INT8_DOT_FLAGS = ("avx512_vnni", "avx_vnni", "amx_int8")
#: bfloat16 matrix units that made bf16 training faster than fp32 (measured: AMX only)
NATIVE_BF16_FLAG = "amx_bf16"
#: any of these lets an engine compute bf16 natively (OpenVINO's bf16 hint)
BF16_FLAGS = ("avx512_bf16", "amx_bf16")


def cpuinfo_path() -> Path:
    """The cpuinfo file this process reads: ``$DEEPFUSENET_CPUINFO`` or ``/proc/cpuinfo``."""
    override = os.environ.get(CPUINFO_ENV)
    return Path(override) if override else CPUINFO


@dataclass(frozen=True)
class Cpu:
    """One CPU as the kit sees it.

    Attributes
    ----------
    model : the ``model name`` line (``platform.processor()`` where cpuinfo has none)
    flags : every feature flag listed
    cores : logical CPUs this process may use
    memory_gib : physical memory, GiB (None where unknown)
    source : the file the flags were read from
    """

    model: str
    flags: frozenset[str]
    cores: int
    memory_gib: float | None
    source: str

    def has(self, flag: str) -> bool:
        return flag in self.flags

    @property
    def int8_dot(self) -> bool:
        """int8 dot-product instructions (VNNI or AMX): full-range int8 weights do not saturate."""
        return any(flag in self.flags for flag in INT8_DOT_FLAGS)

    @property
    def native_bf16(self) -> bool:
        """AMX bf16 units: bf16 training and inference measured faster than fp32."""
        return NATIVE_BF16_FLAG in self.flags

    @property
    def bf16_units(self) -> bool:
        """Any native bf16 arithmetic (AVX512-BF16 or AMX)."""
        return any(flag in self.flags for flag in BF16_FLAGS)

    @property
    def cpu_class(self) -> str:
        """``AMX``, ``AVX-512`` (with or without VNNI), ``AVX2`` or ``x86-64`` (neither)."""
        if "amx_tile" in self.flags or self.native_bf16:
            return "AMX"
        if "avx512f" in self.flags:
            return "AVX-512 + VNNI" if self.int8_dot else "AVX-512"
        if "avx2" in self.flags:
            return "AVX2 + VNNI" if self.int8_dot else "AVX2"
        return "x86-64"

    def missing(self, needed: tuple[str, ...]) -> list[str]:
        """The flags of ``needed`` this CPU lacks."""
        return [flag for flag in needed if flag not in self.flags]

    def line(self) -> str:
        """One line naming the CPU beside a figure, e.g. ``AMD EPYC (AVX2; no AVX-512, VNNI,
        AMX), 2 cores, 23.4 GiB``."""
        have = [flag for flag in FLAGS_THAT_MATTER if flag in self.flags]
        lacking = [
            name
            for name, flags in (
                ("AVX-512", ("avx512f",)),
                ("VNNI", INT8_DOT_FLAGS),
                ("AVX512-BF16", ("avx512_bf16",)),
                ("AMX", ("amx_tile", "amx_bf16", "amx_int8")),
            )
            if not any(flag in self.flags for flag in flags)
        ]
        features = ", ".join(have) or "no flags read"
        if lacking:
            features += "; no " + ", ".join(lacking)
        memory = f", {self.memory_gib:.1f} GiB" if self.memory_gib else ""
        return f"{self.model} [{self.cpu_class}: {features}], {self.cores} cores{memory}"

    def block(self) -> dict[str, Any]:
        """The ``hardware`` block of ``run.json``, ``timing.json`` and the benches' output."""
        return {
            "cpu": self.model,
            "cpu_class": self.cpu_class,
            "flags": [flag for flag in FLAGS_THAT_MATTER if flag in self.flags],
            "int8_dot_product": self.int8_dot,
            "native_bf16": self.native_bf16,
            "cores": self.cores,
            "memory_gib": self.memory_gib,
            "line": self.line(),
        }


def _memory_gib() -> float | None:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return round(int(line.split()[1]) / 2**20, 1)
    except (OSError, ValueError, IndexError):
        return None
    return None


def _cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def read_cpu(path: str | Path | None = None) -> Cpu:
    """This machine's CPU (or the one described by the cpuinfo file ``path``).

    An unreadable file gives a CPU with no flags: every choice then takes its safe branch
    (fp32, 7-bit int8 weights), which is never wrong, only possibly slower.

    Examples
    --------
    >>> import tempfile, os
    >>> with tempfile.NamedTemporaryFile("w", delete=False) as file:
    ...     _ = file.write("model name\\t: Test CPU\\nflags\\t\\t: fpu avx2 fma\\n")
    >>> cpu = read_cpu(file.name); os.remove(file.name)
    >>> cpu.model, cpu.cpu_class, cpu.int8_dot
    ('Test CPU', 'AVX2', False)
    """
    source = Path(path) if path is not None else cpuinfo_path()
    model, flags = "", frozenset()
    try:
        text = source.read_text(encoding="utf-8", errors="replace")
    except OSError:
        text = ""
    for line in text.splitlines():
        key, _, value = line.partition(":")
        key = key.strip()
        if key == "model name" and not model:
            model = value.strip()
        elif key == "flags" and not flags:
            flags = frozenset(value.split())
    model = model or platform.processor() or platform.machine() or "unknown CPU"
    return Cpu(model, flags, _cores(), _memory_gib(), str(source))


def cpu_flags(path: str | Path | None = None) -> set[str]:
    """The feature flags of the cpuinfo file ``path`` (default :func:`cpuinfo_path`); empty where
    it is absent."""
    return set(read_cpu(path).flags)
