"""The runtime's engine choice (no OpenVINO needed) and, where OpenVINO is installed, its parity."""

from __future__ import annotations

import json

import numpy as np
import pytest
from test_dense_inference import expected_probability, write_segmenter
from test_runtime import SIZE, write_colour_model

from deepfusenet.runtime import engines, vegetation_runtime
from deepfusenet.runtime.engines import EngineReport, ParityCheckedSession, resolve_engine

AMX = {"fpu", "avx2", "avx512f", "amx_bf16", "amx_int8"}
VNNI_ONLY = {"avx2", "avx512f", "avx512_vnni"}
PLAIN = {"fpu", "avx2"}


def test_auto_is_resolved_when_the_file_opens_and_openvino_defaults_to_bf16_on_bf16_units():
    engine, precision, reason = resolve_engine("auto", flags=AMX, have_openvino=True)
    assert (engine, precision) == ("auto", None) and "measured on this CPU" in reason
    assert resolve_engine("auto", "bf16", flags=PLAIN, have_openvino=False)[:2] == ("auto", "bf16")
    assert resolve_engine("openvino", flags=AMX, have_openvino=True)[:2] == ("openvino", "bf16")
    assert resolve_engine("openvino", flags=VNNI_ONLY, have_openvino=True)[:2] == (
        "openvino",
        "fp32",
    )


def test_explicit_choices_and_their_errors():
    assert resolve_engine("onnxruntime", flags=AMX, have_openvino=True)[:2] == (
        "onnxruntime",
        "fp32",
    )
    assert resolve_engine("openvino", "fp32", flags=AMX, have_openvino=True)[:2] == (
        "openvino",
        "fp32",
    )
    with pytest.raises(ValueError, match=r"openvino is not installed.*\[openvino\]"):
        resolve_engine("openvino", flags=AMX, have_openvino=False)
    with pytest.raises(ValueError, match="onnxruntime runs fp32 only"):
        resolve_engine("onnxruntime", "bf16", flags=AMX, have_openvino=True)
    with pytest.raises(ValueError, match="--engine 'tpu'"):
        resolve_engine("tpu")
    with pytest.raises(ValueError, match="--engine-precision 'int4'"):
        resolve_engine("auto", "int4")


def test_cpu_flags_read_the_flags_line(tmp_path):
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text("processor\t: 0\nflags\t\t: fpu avx512_bf16 amx_int8\n")
    assert engines.cpu_flags(cpuinfo) == {"fpu", "avx512_bf16", "amx_int8"}
    assert engines.cpu_flags(tmp_path / "absent") == set()


def test_agreement_kinds():
    probabilities = np.array([[0.9, 0.1], [0.2, 0.8]])
    assert engines.agreement(probabilities, probabilities[:, ::-1]) == (0.0, "top-1")
    maps = np.zeros((1, 10, 10, 1))
    flipped = maps.copy()
    flipped[0, 0, 0, 0] = 1.0
    assert engines.agreement(maps, flipped) == (pytest.approx(0.99), "pixel")
    assert engines.min_agreement("pixel") == engines.MIN_PIXEL_AGREEMENT
    assert engines.agreement(maps + 0.6, maps + 0.65, threshold=0.62)[0] == 0.0


class _Wrong:
    """A candidate session whose answers are the opposite of the model's."""

    def __init__(self, path):
        from deepfusenet.runtime.onnx_metadata import load_session

        self.inner = load_session(path)

    def get_modelmeta(self):
        return self.inner.get_modelmeta()

    def get_inputs(self):
        return self.inner.get_inputs()

    def run(self, names, feeds):
        return [1.0 - output for output in self.inner.run(names, feeds)]


def _feeds(rng, size=SIZE):
    shape = (2, size, size, 3)
    return {n: rng.uniform(0, 255, shape).astype(np.float32) for n in ("visual", "thermal")}


def test_a_parity_miss_refuses_naming_engine_and_precision(tmp_path):
    path = write_segmenter(tmp_path / "seg.onnx")
    report = EngineReport("openvino", "bf16", 0.1, "requested", requested="openvino")
    session = ParityCheckedSession(_Wrong(path), path, report, fall_back=False)
    with pytest.raises(ValueError, match="--engine openvino --engine-precision bf16 misses"):
        session.run(["vegetation"], _feeds(np.random.default_rng(0)))


def test_auto_falls_back_loudly_to_onnxruntime_fp32(tmp_path, capsys):
    path = write_segmenter(tmp_path / "seg.onnx")
    report = EngineReport("openvino", "bf16", 0.1, "auto: test", requested="auto")
    session = ParityCheckedSession(_Wrong(path), path, report, fall_back=True)
    feeds = _feeds(np.random.default_rng(0))
    (output,) = session.run(["vegetation"], feeds)
    visual, thermal = feeds["visual"][0], feeds["thermal"][0].mean(axis=2)
    np.testing.assert_allclose(output[0, ..., 0], expected_probability(visual, thermal), atol=1e-5)
    assert (report.engine, report.engine_precision) == ("onnxruntime", "fp32")
    assert "openvino bf16 refused" in report.fallback
    assert "falling back to onnxruntime fp32" in capsys.readouterr().err
    assert report.summary()["engine_fallback"] == report.fallback


def test_default_engine_is_onnxruntime_and_timing_json_says_so(tmp_path, frames):
    path = write_segmenter(tmp_path / "seg.onnx")
    assert vegetation_runtime.main(
        ["--model", str(path), "--visual", str(tmp_path / "f.png"), "--thermal", str(tmp_path / "ir" / "f.png"),
         "--out", str(tmp_path / "out")]
    ) == 0  # fmt: skip
    summary = json.loads((tmp_path / "out" / "timing.json").read_text())["summary"]
    assert (summary["engine"], summary["engine_precision"]) == ("onnxruntime", "fp32")
    assert summary["engine_fallback"] is None and summary["startup_s"] >= 0


def test_openvino_fp32_matches_onnxruntime_on_both_model_kinds(tmp_path):
    pytest.importorskip("openvino")
    rng = np.random.default_rng(1)
    for path, size in [
        (write_segmenter(tmp_path / "seg.onnx"), 41),
        (write_colour_model(tmp_path / "cls.onnx"), SIZE),
    ]:
        feeds = _feeds(rng, size)
        reference = engines.open_engine(path)[0]
        openvino, report = engines.open_engine(
            path, engine="openvino", precision="fp32", cache_dir=tmp_path / "cache"
        )
        assert [i.name for i in openvino.get_inputs()] == ["visual", "thermal"]
        assert openvino.get_modelmeta().custom_metadata_map == (
            reference.get_modelmeta().custom_metadata_map
        )
        expected = reference.run(None, feeds)[0]
        np.testing.assert_allclose(openvino.run(None, feeds)[0], expected, atol=1e-5)
        assert report.parity is not None and report.fallback is None
        assert report.summary()["engine"] == "openvino" and report.startup_s > 0


def test_runtime_on_openvino_records_engine_in_timing_json(tmp_path, frames):
    pytest.importorskip("openvino")
    path = write_segmenter(tmp_path / "seg.onnx")
    assert vegetation_runtime.main(
        ["--model", str(path), "--visual", str(tmp_path / "f.png"), "--thermal", str(tmp_path / "ir" / "f.png"),
         "--out", str(tmp_path / "out"), "--engine", "openvino", "--engine-precision", "bf16",
         "--engine-cache", str(tmp_path / "cache")]
    ) == 0  # fmt: skip
    summary = json.loads((tmp_path / "out" / "timing.json").read_text())["summary"]
    assert (summary["engine"], summary["engine_precision"]) == ("openvino", "bf16")
    assert "pixel agreement" in summary["engine_parity"]
    assert "(bar 99.5%)" in summary["engine_parity"]
    assert any((tmp_path / "cache").iterdir())


def test_open_runtime_checks_a_segmenter_at_its_operating_threshold(tmp_path):
    pytest.importorskip("openvino")
    path = write_segmenter(tmp_path / "seg.onnx")  # metadata threshold 0.7
    runtime = vegetation_runtime.open_runtime(
        path, engine="openvino", engine_precision="fp32", cache_dir=tmp_path / "cache"
    )
    assert isinstance(runtime.session, ParityCheckedSession)
    assert runtime.session.threshold == pytest.approx(0.7) == runtime.threshold
    assert (runtime.engine.engine, runtime.engine.requested) == ("openvino", "openvino")


def test_auto_without_openvino_announces_and_records_running_onnxruntime(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.setattr(engines, "openvino_installed", lambda: False)
    path = write_segmenter(tmp_path / "seg.onnx")
    session, report = engines.open_engine(path, engine="auto")
    assert (report.engine, report.engine_precision, report.requested) == (
        "onnxruntime",
        "fp32",
        "auto",
    )
    assert "openvino is not installed" in report.fallback
    assert report.fallback.endswith("running onnxruntime fp32")
    assert f"engine: {report.fallback}" in capsys.readouterr().err
    assert not isinstance(session, ParityCheckedSession)


def test_auto_falls_back_when_openvino_cannot_compile_the_file(tmp_path, monkeypatch, capsys):
    def refuse(path, *args, **kwargs):
        raise ValueError(f"{path} does not compile in OpenVINO: unsupported op")

    monkeypatch.setattr(engines, "openvino_installed", lambda: True)
    monkeypatch.setattr(engines, "cpu_flags", lambda: AMX)
    monkeypatch.setattr(engines, "OpenVinoSession", refuse)
    path = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(path, np.random.default_rng(5))
    _, report = engines.open_engine(path, engine="auto")
    assert report.engine == "onnxruntime" and "openvino fp32 did not open" in report.fallback
    assert "unsupported op" in capsys.readouterr().err
    with pytest.raises(ValueError, match="does not compile in OpenVINO"):
        engines.open_engine(path, engine="openvino", precision="fp32")  # explicit: no fallback


def _store_pairs(path, rng, size=41):
    """Attach onnxruntime's outputs on two frame pairs to the file, as export.py does."""
    import onnx

    from deepfusenet.runtime import parity_pairs
    from deepfusenet.runtime.onnx_metadata import load_session

    reference = load_session(path)
    feeds = tuple(
        {n: rng.integers(0, 256, (1, size, size + 6, 3)).astype(np.float32) for n in ("visual", "thermal")}
        for _ in range(2)
    )  # fmt: skip
    outputs = tuple(reference.run(None, f)[0] for f in feeds)
    pairs = parity_pairs.StoredPairs(feeds, outputs, "2 test frames")
    model = onnx.load(str(path))
    parity_pairs.attach_pairs(model, pairs)
    onnx.save(model, str(path))
    return pairs


def test_a_miss_on_the_stored_pairs_refuses_before_any_frame(tmp_path):
    path = write_segmenter(tmp_path / "seg.onnx")
    pairs = _store_pairs(path, np.random.default_rng(3))
    report = EngineReport("openvino", "bf16", 0.1, "requested", requested="openvino")
    session = ParityCheckedSession(_Wrong(path), path, report, fall_back=False)
    with pytest.raises(
        ValueError, match=r"openvino --engine-precision bf16 misses.*stored pairs \(2 test frames\)"
    ):
        session.check_stored(pairs)
    assert report.parity_s >= 0 and report.summary()["engine_parity_s"] == report.parity_s
    report = EngineReport("openvino", "int8", 0.1, "requested", requested="openvino")
    session = ParityCheckedSession(_Wrong(path), path, report, fall_back=False)
    with pytest.raises(
        ValueError, match=r"--engine openvino on the int8 export .*seg\.onnx misses"
    ):
        session.check_stored(pairs)


def test_auto_falls_back_on_a_stored_pair_miss_and_runs_onnxruntime(tmp_path, capsys):
    path = write_segmenter(tmp_path / "seg.onnx")
    pairs = _store_pairs(path, np.random.default_rng(3))
    report = EngineReport("openvino", "fp32", 0.1, "auto: test", requested="auto")
    session = ParityCheckedSession(_Wrong(path), path, report, fall_back=True)
    session.check_stored(pairs)
    assert session.checked and report.engine == "onnxruntime"
    assert "openvino fp32 refused" in report.fallback and "stored pairs" in report.parity
    assert "falling back to onnxruntime fp32" in capsys.readouterr().err
    (output,) = session.run(None, pairs.feeds[0])
    np.testing.assert_allclose(output, pairs.outputs[0], atol=1e-6)


def test_openvino_is_checked_on_the_stored_pairs_when_it_opens(tmp_path):
    pytest.importorskip("openvino")
    path = write_segmenter(tmp_path / "seg.onnx")
    _store_pairs(path, np.random.default_rng(4))
    session, report = engines.open_engine(
        path, engine="openvino", precision="fp32", cache_dir=tmp_path / "cache"
    )
    assert session.checked and report.fallback is None
    assert "stored pairs (2 test frames)" in report.parity
    assert "pixel agreement 100.00%" in report.parity and "(bar 99.5%)" in report.parity


def test_the_runtime_constructors_take_the_engine_keywords(tmp_path, frames):
    pytest.importorskip("openvino")
    from deepfusenet.runtime.dense_inference import DenseRuntime

    visual, thermal = frames
    dense = write_segmenter(tmp_path / "seg.onnx")
    windows = write_colour_model(tmp_path / "cls.onnx")
    cache = {"cache_dir": tmp_path / "cache"}
    for runtime_class, path in (
        (DenseRuntime, dense),
        (vegetation_runtime.VegetationRuntime, windows),
    ):
        default = runtime_class(path)
        assert (default.engine.engine, default.engine.engine_precision) == ("onnxruntime", "fp32")
        chosen = runtime_class(path, engine="openvino", engine_precision="fp32", **cache)
        assert (chosen.engine.engine, chosen.engine.requested) == ("openvino", "openvino")
        np.testing.assert_allclose(
            chosen.probability_map(visual, thermal), default.probability_map(visual, thermal),
            atol=1e-5,
        )  # fmt: skip
        assert chosen.engine.parity is not None
        with pytest.raises(ValueError, match="already opened session was given together"):
            runtime_class(path, session=default.session, engine="openvino")


def test_the_cli_records_autos_fallback_in_timing_json(tmp_path, frames, monkeypatch, capsys):
    monkeypatch.setattr(engines, "openvino_installed", lambda: False)
    path = write_segmenter(tmp_path / "seg.onnx")
    assert vegetation_runtime.main(
        ["--model", str(path), "--visual", str(tmp_path / "f.png"), "--thermal", str(tmp_path / "ir" / "f.png"),
         "--out", str(tmp_path / "out"), "--engine", "auto"]
    ) == 0  # fmt: skip
    summary = json.loads((tmp_path / "out" / "timing.json").read_text())["summary"]
    assert (summary["engine"], summary["engine_requested"]) == ("onnxruntime", "auto")
    assert "openvino is not installed" in summary["engine_fallback"]
    assert summary["engine_fallback"] in capsys.readouterr().err
