"""--precision auto: bf16 where /proc/cpuinfo lists amx_bf16, fp32 elsewhere."""

from __future__ import annotations

import pytest

from deepfusenet.training.precision import has_native_bf16, resolve_precision

AMX = "processor\t: 0\nflags\t\t: fpu sse2 avx512f avx512_bf16 amx_tile amx_bf16 amx_int8\n"
NO_AMX = "processor\t: 0\nflags\t\t: fpu sse2 avx2 avx512f avx512_bf16\n"


@pytest.mark.parametrize(("cpuinfo", "expected"), [(AMX, "bf16"), (NO_AMX, "fp32")])
def test_auto_follows_the_amx_flag(tmp_path, cpuinfo, expected):
    path = tmp_path / "cpuinfo"
    path.write_text(cpuinfo)
    assert has_native_bf16(path) is (expected == "bf16")
    assert resolve_precision("auto", path) == expected


def test_explicit_precisions_stay_and_unreadable_cpuinfo_means_fp32(tmp_path):
    assert resolve_precision("fp32", tmp_path / "missing") == "fp32"
    assert resolve_precision("bf16", tmp_path / "missing") == "bf16"
    assert resolve_precision("auto", tmp_path / "missing") == "fp32"


def test_unknown_precision_is_refused():
    with pytest.raises(ValueError, match="--precision 'fp16'"):
        resolve_precision("fp16")
