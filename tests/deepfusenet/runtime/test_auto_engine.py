"""Every session is checked on the stored pairs; ``auto`` measures, falls back, caches (no OpenVINO
needed: CPUs are faked with ``DEEPFUSENET_CPUINFO``, so these hold on AVX2, AVX-512 and AMX alike).

The saturation of int8 u8 x s8 kernels on a CPU without VNNI / AMX is simulated by an int8 file
(``seg.int8.onnx``, metadata ``int8-qdq``) whose graph computes the opposite of the fp32 file's
while it carries the fp32 file's stored pairs, as the export writes them.
"""

from __future__ import annotations

import json
import os

import cv2
import numpy as np
import onnx
import pytest
from onnx import numpy_helper
from test_dense_inference import write_segmenter
from test_engines import _store_pairs

from deepfusenet.runtime import auto_engine, engine_decisions, engines, hardware, vegetation_runtime
from deepfusenet.runtime.dense_inference import DenseRuntime
from deepfusenet.runtime.onnx_metadata import PREFIX, load_session

AVX2 = ("fpu", "avx2", "fma")
NO_OPENVINO = "openvino is not installed (pip install '.[openvino]')"
AMX = ("fpu", "avx2", "fma", "avx512f", "avx512_vnni", "avx512_bf16", "amx_tile", "amx_bf16", "amx_int8")  # fmt: skip


def fake_cpu(tmp_path, monkeypatch, flags, model="AMD EPYC 7B13 (fake)"):
    """Make this process read a CPU with ``flags`` (hardware.CPUINFO_ENV)."""
    path = tmp_path / f"cpuinfo-{len(flags)}-{abs(hash(model)) % 1000}"
    path.write_text(f"processor\t: 0\nmodel name\t: {model}\nflags\t\t: {' '.join(flags)}\n")
    monkeypatch.setenv(hardware.CPUINFO_ENV, str(path))
    return hardware.read_cpu()


def write_int8_sibling(fp32_path, *, reproduces: bool, scheme: str | None = "vnni"):
    """``X.int8.onnx`` beside ``X.onnx``: int8 metadata, the fp32 file's stored pairs; its graph
    reproduces them (``reproduces``) or computes the opposite (a saturating int8 kernel's wreck)."""
    model = onnx.load(str(fp32_path))
    if not reproduces:
        (ten,) = [t for t in model.graph.initializer if t.name == "ten"]
        ten.CopyFrom(numpy_helper.from_array(np.array(-10.0, np.float32), "ten"))
    props = {p.key: p.value for p in model.metadata_props}
    props[PREFIX + "precision"] = "int8-qdq"
    if scheme is not None:
        props[engines.INT8_SCHEME_KEY] = scheme
    del model.metadata_props[:]
    for key, value in props.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    path = engines.int8_sibling(fp32_path)
    onnx.save(model, str(path))
    return path


@pytest.fixture
def exported(tmp_path):
    """seg.onnx with stored pairs, and a saturating seg.int8.onnx beside it."""
    fp32 = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(fp32, np.random.default_rng(7))
    return fp32, write_int8_sibling(fp32, reproduces=False)


@pytest.fixture
def no_openvino(monkeypatch):
    monkeypatch.setattr(engines, "openvino_installed", lambda: False)


def _cli(tmp_path, model, out, *extra):
    argv = ["--model", str(model), "--visual", str(tmp_path / "f.png"), "--thermal",
            str(tmp_path / "ir" / "f.png"), "--out", str(out), "--engine-cache",
            str(tmp_path / "cache"), *extra]  # fmt: skip
    return vegetation_runtime.main(argv)


def _mask(out):
    return cv2.imread(str(out / "f_mask.png"), cv2.IMREAD_UNCHANGED)


# --- every session is checked when it opens -------------------------------------------------


def test_onnxruntime_fp32_is_checked_on_the_stored_pairs_too(exported):
    fp32, _ = exported
    session, report = engines.open_engine(fp32)
    assert isinstance(session, engines.ParityCheckedSession) and session.checked
    assert report.parity.startswith("onnxruntime fp32 vs onnxruntime fp32 on the 3854 pixel")
    assert "stored pairs (2 test frames)" in report.parity and report.parity_s >= 0
    assert report.summary()["engine_parity_s"] == report.parity_s


@pytest.mark.parametrize(
    "flags, says",
    [
        (AVX2, r"lacks avx512_vnni, avx_vnni, amx_int8: int8 u8 x s8 kernels saturate"),
        (AMX, r"has int8 dot products, so the int8 copy itself loses too much"),
    ],
)
def test_explicit_onnxruntime_on_a_missing_int8_file_is_refused_naming_the_cpu(
    tmp_path, monkeypatch, exported, flags, says
):
    fake_cpu(tmp_path, monkeypatch, flags)
    fp32, int8 = exported
    with pytest.raises(ValueError, match=rf"int8 export .*seg\.int8\.onnx misses.*{says}") as error:
        engines.open_engine(int8, engine="onnxruntime")
    assert "AMD EPYC 7B13 (fake)" in str(error.value)
    assert f"use the fp32 file {fp32}" in str(error.value)
    assert ("--int8-scheme portable" in str(error.value)) == (flags == AVX2)


def test_a_portable_int8_file_that_misses_is_not_blamed_on_saturation(tmp_path, monkeypatch):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32 = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(fp32, np.random.default_rng(7))
    int8 = write_int8_sibling(fp32, reproduces=False, scheme="portable")
    with pytest.raises(ValueError, match="scheme is 'portable'.*saturation is not the cause"):
        engines.open_engine(int8)


def test_the_cli_refuses_a_missing_int8_file_and_writes_no_mask(tmp_path, monkeypatch, frames, exported, capsys):  # fmt: skip
    fake_cpu(tmp_path, monkeypatch, AVX2)
    _, int8 = exported
    assert _cli(tmp_path, int8, tmp_path / "out", "--engine", "onnxruntime") == 2
    assert "lacks avx512_vnni, avx_vnni, amx_int8" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_passing_int8_file_runs_in_onnxruntime(tmp_path, monkeypatch):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32 = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(fp32, np.random.default_rng(7))
    int8 = write_int8_sibling(fp32, reproduces=True)
    _, report = engines.open_engine(int8)
    assert (report.engine, report.engine_precision) == ("onnxruntime", "int8")
    assert "pixel agreement 100.00%" in report.parity


# --- auto: falls back from the int8 file to the fp32 one ------------------------------------


def test_auto_on_a_missing_int8_file_runs_the_fp32_file_and_writes_its_masks(
    tmp_path, monkeypatch, frames, exported, capsys
):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32, int8 = exported
    assert _cli(tmp_path, fp32, tmp_path / "reference", "--engine", "onnxruntime") == 0
    capsys.readouterr()
    assert _cli(tmp_path, int8, tmp_path / "out", "--engine", "auto") == 0
    err = capsys.readouterr().err
    document = json.loads((tmp_path / "out" / "timing.json").read_text())
    summary = document["summary"]
    assert summary["engine_file"] == str(fp32) and summary["engine_precision"] == "fp32"
    fallback = summary["engine_fallback"]
    assert "onnxruntime int8 (seg.int8.onnx) missed its stored pairs" in fallback
    assert "lacks avx512_vnni, avx_vnni, amx_int8" in fallback
    assert fallback.endswith("(seg.onnx)") and f"engine: {fallback}" in err
    np.testing.assert_array_equal(_mask(tmp_path / "out"), _mask(tmp_path / "reference"))
    unchecked = DenseRuntime(int8, session=load_session(int8))  # what it would have written
    visual, thermal = frames
    wrecked = (unchecked.probability_map(visual, thermal) > unchecked.threshold) * 255
    assert (wrecked != _mask(tmp_path / "reference")).mean() > 0.5
    assert document["hardware"] == hardware.read_cpu().block()
    assert document["hardware"]["cpu"] == "AMD EPYC 7B13 (fake)"


def test_auto_without_the_fp32_file_refuses_naming_the_file_to_export(
    tmp_path, monkeypatch, frames, exported, no_openvino, capsys
):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32, int8 = exported
    fp32.unlink()
    with pytest.raises(ValueError, match=rf"fp32 file beside it, {fp32}, is absent: export it"):
        engines.open_engine(int8, engine="auto")
    assert _cli(tmp_path, int8, tmp_path / "out", "--engine", "auto") == 2
    assert "lacks avx512_vnni" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_auto_without_stored_pairs_checks_an_int8_file_against_the_fp32_one_at_first_run(
    tmp_path, monkeypatch, no_openvino, capsys
):
    fp32 = write_segmenter(tmp_path / "seg.onnx")  # no stored pairs: an older export
    int8 = write_int8_sibling(fp32, reproduces=False)
    session, report = engines.open_engine(int8, engine="auto")
    assert "stores no parity pairs" in report.fallback
    feeds = {n: np.full((1, 9, 9, 3), v, np.float32) for n, v in (("visual", 200), ("thermal", 0))}
    (output,) = session.run(None, feeds)
    assert output.min() > 0.99  # the fp32 file's answer (200 - 0 -> sigmoid(20))
    assert report.engine == "onnxruntime" and report.file == str(fp32)
    assert "falling back to onnxruntime fp32 on" in capsys.readouterr().err
    with pytest.raises(ValueError, match="int8 export .*misses its parity bar"):
        engines.open_engine(int8, engine="onnxruntime")[0].run(None, feeds)


# --- auto: the candidates, and the fastest that passes --------------------------------------


def test_candidates_follow_the_cpu_and_the_files_beside(tmp_path, monkeypatch, exported):
    fp32, int8 = exported
    props = {}
    amx, avx2 = fake_cpu(tmp_path, monkeypatch, AMX), fake_cpu(tmp_path, monkeypatch, AVX2, "x")

    def labels(path, cpu, **kwargs):
        options = {"precision": None, "have_openvino": True, **kwargs}
        found, notes = auto_engine.candidates(path, props, cpu=cpu, **options)
        return [c.label for c in found], notes

    assert labels(fp32, amx)[0] == [
        "onnxruntime fp32 (seg.onnx)", "onnxruntime int8 (seg.int8.onnx)", "openvino fp32 (seg.onnx)",
        "openvino int8 (seg.int8.onnx)", "openvino bf16 (seg.onnx)",
    ]  # fmt: skip
    assert "openvino bf16 (seg.onnx)" not in labels(fp32, avx2)[0]
    assert "openvino bf16 (seg.onnx)" in labels(fp32, avx2, precision="bf16")[0]
    assert "openvino bf16 (seg.onnx)" not in labels(fp32, amx, precision="fp32")[0]
    found, notes = labels(fp32, amx, have_openvino=False)
    assert found == ["onnxruntime fp32 (seg.onnx)", "onnxruntime int8 (seg.int8.onnx)"]
    assert "openvino is not installed" in notes[0]
    int8.unlink()
    assert labels(fp32, avx2, have_openvino=False)[0] == ["onnxruntime fp32 (seg.onnx)"]


@pytest.mark.parametrize("times, picked", [((5e-3, 1e-3), "int8"), ((1e-3, 5e-3), "fp32")])
def test_auto_picks_the_fastest_that_passes(tmp_path, monkeypatch, no_openvino, times, picked):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32 = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(fp32, np.random.default_rng(7))
    write_int8_sibling(fp32, reproduces=True)
    measured = iter(times)
    monkeypatch.setattr(auto_engine, "_time_per_call", lambda session, pairs: next(measured))
    _, report = engines.open_engine(fp32, engine="auto")
    assert report.engine_precision == picked  # no candidate refused: only openvino's absence said
    name = "seg.int8.onnx" if picked == "int8" else "seg.onnx"
    assert report.fallback == f"auto: {NO_OPENVINO}; running onnxruntime {picked} ({name})"
    figures = [(c["engine_precision"], c["per_call_s"], c["passed"]) for c in report.auto["candidates"]]  # fmt: skip
    assert figures == [("fp32", times[0], True), ("int8", times[1], True)]
    assert report.summary()["engine_auto"]["chosen"]["file"] == report.file


# --- auto: the decision cache ----------------------------------------------------------------


def test_the_decision_is_cached_reused_and_invalidated_when_its_key_changes(
    tmp_path, monkeypatch, exported, no_openvino, decisions_in_tmp, capsys
):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32, int8 = exported
    _, first = engines.open_engine(int8, engine="auto")
    written = engine_decisions.decision_file(decisions_in_tmp, int8)
    assert first.auto["cached"] is False and first.auto["cache_file"] == str(written)
    document = json.loads(written.read_text())
    assert document["decision"]["chosen"]["file"] == str(fp32)
    assert document["key"]["cpu"] == "AMD EPYC 7B13 (fake)" and "avx2" in document["key"]["flags"]
    assert "cached in" in capsys.readouterr().err

    def no_timing(session, pairs):
        raise AssertionError("a reused decision must not be timed again")

    monkeypatch.setattr(auto_engine, "_time_per_call", no_timing)
    _, again = engines.open_engine(int8, engine="auto")
    assert again.auto["cached"] is True and again.file == str(fp32)
    assert "pixel agreement 100.00%" in again.parity and again.parity_s is not None
    assert "reusing the decision cached in" in capsys.readouterr().err
    assert again.fallback == first.fallback

    monkeypatch.undo()  # timing back, and the real CPU; then a CPU with other flags
    monkeypatch.setattr(engine_decisions, "DEFAULT_DIR", decisions_in_tmp)
    monkeypatch.setattr(engines, "openvino_installed", lambda: False)
    fake_cpu(tmp_path, monkeypatch, AMX, "Intel Xeon (fake)")
    _, other_cpu = engines.open_engine(int8, engine="auto")
    assert other_cpu.auto["cached"] is False
    assert other_cpu.auto["cache_status"] == "key changed (cpu, flags)"
    stat = int8.stat()
    os.utime(int8, ns=(stat.st_atime_ns, stat.st_mtime_ns + 10**9))
    _, rewritten = engines.open_engine(int8, engine="auto")
    assert rewritten.auto["cache_status"] == "key changed (files)"
    _, other_precision = engines.open_engine(int8, engine="auto", precision="fp32")
    assert other_precision.auto["cache_status"] == "key changed (precision)"


def test_a_decision_file_is_written_atomically_and_a_broken_one_is_measured_again(
    tmp_path, monkeypatch, exported, no_openvino, decisions_in_tmp
):
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32, _ = exported
    engines.open_engine(fp32, engine="auto")
    written = engine_decisions.decision_file(decisions_in_tmp, fp32)
    assert [p.name for p in decisions_in_tmp.iterdir()] == [written.name]  # no temp left
    written.write_text("{not json")
    _, report = engines.open_engine(fp32, engine="auto")
    assert report.auto["cache_status"].startswith("unreadable")
    assert json.loads(written.read_text())["decision"]["chosen"]["file"] == str(fp32)


def test_the_engine_cache_option_holds_the_decisions_too(tmp_path, exported, no_openvino):
    fp32, _ = exported
    _, report = engines.open_engine(fp32, engine="auto", cache_dir=tmp_path / "cache")
    assert report.auto["cache_file"].startswith(str(tmp_path / "cache" / "auto_engine"))


def test_auto_measures_openvino_too_where_it_is_installed(tmp_path, monkeypatch, exported):
    pytest.importorskip("openvino")
    fake_cpu(tmp_path, monkeypatch, AVX2)
    fp32, int8 = exported
    _, report = engines.open_engine(int8, engine="auto", cache_dir=tmp_path / "cache")
    measured = {(c["engine"], c["engine_precision"]): c["passed"] for c in report.auto["candidates"]}  # fmt: skip
    assert measured == {
        ("onnxruntime", "int8"): False, ("onnxruntime", "fp32"): True,
        ("openvino", "int8"): False, ("openvino", "fp32"): True,
    }  # fmt: skip
    assert report.file == str(fp32) and "openvino int8 (seg.int8.onnx) missed" in report.fallback
