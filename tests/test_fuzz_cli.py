"""Every command line, fed broken input: exit code 2, an error naming the file or option, no
traceback, and nothing left under its output path.

Inputs: 0-byte and truncated PNG/JPEG, a PNG header claiming 100000 x 100000 pixels, a text file
named .png, float thermal frames with NaN/inf, wrong channel counts, mismatched sizes, a folder
where a file is expected (also given to the runtime with a valid tiny ONNX model), an empty folder, a non-UTF-8 file name, JSON with missing keys or wrong
shapes, bad numbers. Each case runs the command's ``main(argv)`` in this process (the command
lines' own entry points), so the suite pays no interpreter start per case.
"""

from __future__ import annotations

import importlib
import json
import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np
import pytest


def _png_chunk(kind: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))


def _huge_png() -> bytes:
    """A complete PNG stream (IHDR, one IDAT, IEND) whose header claims 100000 x 100000 RGB."""
    header = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 2, 0, 0, 0)
    idat = zlib.compress(b"\x00" * 64)
    return (b"\x89PNG\r\n\x1a\n" + _png_chunk(b"IHDR", header) + _png_chunk(b"IDAT", idat)
            + _png_chunk(b"IEND", b""))  # fmt: skip


@pytest.fixture(scope="module")
def bad(tmp_path_factory) -> dict[str, Path]:
    """Broken files and folders, by name."""
    root = tmp_path_factory.mktemp("bad")
    good = np.full((48, 64, 3), 120, np.uint8)
    good[10:30, 10:30] = (30, 140, 30)
    ok, png = cv2.imencode(".png", good)
    ok, jpeg = cv2.imencode(".jpg", good)
    files = {
        "empty.png": b"",
        "truncated.png": png.tobytes()[: len(png) // 2],
        "truncated.jpg": jpeg.tobytes()[: len(jpeg) // 2],
        "huge.png": _huge_png(),
        "text.png": b"this is not an image\n",
        "bad.json": b'{"K": [[1, 0, 0], [0, 1',
        "list.json": b"[1, 2, 3]",
        "missing_keys.json": b'{"method": "mei"}',
        "model.keras": b"not a zip file",
        "truncated.xml": b'<?xml version="1.0"?>\n<opencv_storage>\n<imageSize>640 4',
        "no_points.xml": b'<?xml version="1.0"?>\n<opencv_storage>\n<imageSize>640 480'
        b"</imageSize>\n</opencv_storage>\n",
        "wrong_shapes.json": json.dumps(
            {
                "image_size": [640, 480],
                "views": [
                    {
                        "name": f"{i}.jpg",
                        "object_points": [[0, 0], [1, 0], [0, 1], [1, 1]],
                        "image_points": [[1, 2, 3]] * 4,
                    }
                    for i in range(3)
                ],
            }
        ).encode(),
        "nan_points.json": json.dumps(
            {
                "image_size": [640, 480],
                "views": [
                    {
                        "name": f"{i}.jpg",
                        "object_points": [[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]],
                        "image_points": [[float("nan"), 2]] * 4,
                    }
                    for i in range(3)
                ],
            }
        ).encode(),
        "model.onnx": b"not an onnx graph",
    }
    paths = {}
    for name, data in files.items():
        (root / name).write_bytes(data)
        paths[name] = root / name
    paths["folder.png"] = root / "folder.png"
    paths["folder.png"].mkdir()
    paths["empty_dir"] = root / "empty_dir"
    paths["empty_dir"].mkdir()
    paths["missing"] = root / "does_not_exist"
    nan_thermal = np.full((48, 64), 20.0, np.float32)
    nan_thermal[0, 0], nan_thermal[0, 1] = np.nan, np.inf
    cv2.imwrite(str(root / "nan_thermal.tiff"), nan_thermal)
    paths["nan_thermal.tiff"] = root / "nan_thermal.tiff"
    for name, image in (("good.png", good), ("small.png", good[:24, :32, 1]),
                        ("rgb16.png", np.full((48, 64, 3), 3000, np.uint16))):  # fmt: skip
        cv2.imwrite(str(root / name), image)
        paths[name] = root / name
    return paths


def scene_folder(root: Path, visual: bytes | None = None, ir: bytes | None = None,
                 ir_name: str = "s1.png", visual_name: str = "s1.png") -> Path:  # fmt: skip
    """visual/, ir/, masks/ with three good scenes; scene s1's frames replaced when given."""
    visual_frame = np.full((48, 64, 3), 120, np.uint8)
    visual_frame[10:30, 10:30] = (30, 140, 30)
    thermal = np.full((48, 64), 170, np.uint8)
    thermal[:6], thermal[10:30, 10:30] = 20, 90
    mask = np.zeros((48, 64), np.uint8)
    mask[10:30, 10:30] = 255
    for folder in ("visual", "ir", "masks"):
        (root / folder).mkdir(parents=True, exist_ok=True)
    for name in ("s0", "s1", "s2"):
        cv2.imwrite(str(root / "visual" / f"{name}.png"), visual_frame)
        cv2.imwrite(str(root / "ir" / f"{name}.png"), thermal)
        cv2.imwrite(str(root / "masks" / f"{name}.png"), mask)
    if visual is not None:
        (root / "visual" / "s1.png").unlink()
        (root / "visual" / visual_name).write_bytes(visual)
    if ir is not None:
        (root / "ir" / "s1.png").unlink()
        (root / "ir" / ir_name).write_bytes(ir)
    return root


def pair_folder(root: Path, broken: bytes) -> Path:
    """A plants18-layout dataset, two classes, whose visual train/grass/a.png is ``broken``."""
    frame = np.full((32, 32, 3), 100, np.uint8)
    for tree in ("images", "IRimages"):
        for split in ("train", "val", "test"):
            for label in ("grass", "non_vegetation"):
                folder = root / tree / split / label
                folder.mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(folder / "a.png"), frame if tree == "images" else frame[:, :, 0])
    (root / "images" / "train" / "grass" / "a.png").write_bytes(broken)
    return root


def _call(module: str, argv: list[str]) -> int:
    main = importlib.import_module(module).main
    try:
        code = main(argv)
    except SystemExit as exit_:  # argparse refusals
        code = exit_.code
    return code


def _listing(path: Path) -> list[str]:
    if not path.exists():
        return []
    if path.is_file():
        return [path.name]
    return sorted(str(p.relative_to(path)) for p in path.rglob("*"))


def check_refused(module, argv, out: Path, named: str, capsys) -> str:
    """Run; assert exit 2, ``named`` in the error, no traceback, nothing new at ``out``."""
    before = _listing(out)
    capsys.readouterr()
    code = _call(module, [str(a) for a in argv])
    captured = capsys.readouterr()
    err = captured.err + captured.out  # check_data lists the problems on standard output
    assert code == 2, f"exit {code}; stderr: {err[-1500:]}"
    assert str(named) in err, f"{named!r} not named in: {err[-1500:]}"
    assert "Traceback" not in err
    assert _listing(out) == before, f"{out} holds {_listing(out)} after the refusal"
    return err


# --- the preprocessing CLI: broken frames in a scene folder --------------------------------
FRAME_CASES = {
    # case: (visual bytes key or None, ir bytes key or None, what the error says)
    "visual 0-byte": ("empty.png", None, "cannot be decoded"),
    "visual truncated PNG": ("truncated.png", None, "no IEND"),
    "visual truncated JPEG": ("truncated.jpg", None, "truncated"),
    "visual 100000 x 100000 header": ("huge.png", None, "cannot be decoded"),
    "visual text named .png": ("text.png", None, "cannot be decoded"),
    "ir 0-byte": (None, "empty.png", "cannot be decoded"),
    "ir truncated PNG": (None, "truncated.png", "no IEND"),
    "ir NaN/inf float TIFF": (None, "nan_thermal.tiff", "pixel type float32"),
    "ir colour photograph": (None, "good.png", "colour photograph"),
    "ir other size": (None, "small.png", "--resize-ir"),
}


@pytest.mark.parametrize("case", sorted(FRAME_CASES))
def test_preprocessing_cli_refuses_a_broken_frame(case, bad, tmp_path, capsys):
    visual_key, ir_key, said = FRAME_CASES[case]
    visual = None if visual_key is None else bad[visual_key].read_bytes()
    ir = None if ir_key is None else bad[ir_key].read_bytes()
    suffix = Path(ir_key or "x.png").suffix
    root = scene_folder(tmp_path / "scenes", visual, ir, ir_name=f"s1{suffix}")
    out = tmp_path / "out"
    broken = root / ("visual/s1.png" if visual_key else f"ir/s1{suffix}")
    err = check_refused("preprocessing.__main__", ["--visual", root / "visual", "--ir",
                        root / "ir", "--masks", root / "masks", "--out", out, "--quiet",
                        "--time-of-day", "day"], out, broken, capsys)  # fmt: skip
    assert said in err


def test_preprocessing_cli_non_utf8_name_is_named(tmp_path):
    import subprocess
    import sys

    root = scene_folder(tmp_path / "scenes")
    (root / "visual" / "s1.png").rename(root / "visual" / os.fsdecode(b"s\xff.png"))
    out = tmp_path / "out"
    repo = Path(__file__).resolve().parents[1]
    done = subprocess.run([sys.executable, "-m", "preprocessing", "--visual", root / "visual",
                           "--ir", root / "ir", "--out", out, "--quiet"], capture_output=True,
                          env={**os.environ, "PYTHONPATH": str(repo)}, timeout=120)  # fmt: skip
    err = done.stderr.decode("utf-8", "backslashreplace")
    assert done.returncode == 2 and "Traceback" not in err, err
    assert "s1.png" in err and ("s\\udcff.png" in err or "s\\xff.png" in err)  # escaped
    assert not out.exists()


# --- every command: missing, empty, wrong-type inputs and bad numbers ------------------------
class _AnyPath(dict):
    """Stands in for the ``bad`` fixture when only the case names are wanted."""

    def __missing__(self, key: str) -> Path:
        return Path(key)


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads files whatever their permissions")
def test_an_unreadable_frame_is_named(bad, tmp_path, capsys):
    root = scene_folder(tmp_path / "scenes")
    (root / "visual" / "s1.png").chmod(0)
    out = tmp_path / "out"
    check_refused("preprocessing.__main__", ["--visual", root / "visual", "--ir", root / "ir",
                  "--out", out, "--quiet"], out, root / "visual" / "s1.png", capsys)  # fmt: skip


def _cases(bad: dict[str, Path], tmp: Path) -> dict[str, tuple[str, list, Path, str]]:
    """case: (module, argv, output path, what the error must name)."""
    out, scenes = tmp / "out", tmp / "scenes"  # scenes: made by prepare_scenes
    return {
        "preprocessing: empty folders": ("preprocessing.__main__", ["--visual", bad["empty_dir"],
            "--ir", bad["empty_dir"], "--out", out], out, bad["empty_dir"]),
        "preprocessing: missing folder": ("preprocessing.__main__", ["--visual", bad["missing"],
            "--ir", scenes / "ir", "--out", out], out, bad["missing"]),
        "preprocessing: bad reg.json": ("preprocessing.__main__", ["--visual", scenes / "visual",
            "--ir", scenes / "ir", "--out", out, "--registration", bad["bad.json"]], out,
            bad["bad.json"]),
        "preprocessing: negative --max-histograms": ("preprocessing.__main__", ["--visual",
            scenes / "visual", "--ir", scenes / "ir", "--out", out, "--max-histograms", "-3"],
            out, "--max-histograms"),
        "preprocessing: --thermal-classes 7": ("preprocessing.__main__", ["--visual",
            scenes / "visual", "--ir", scenes / "ir", "--out", out, "--thermal-classes", "7"],
            out, "--thermal-classes"),
        "register: empty folders": ("preprocessing.register", ["--visual", bad["empty_dir"],
            "--ir", bad["empty_dir"], "--out", out / "reg.json"], out, bad["empty_dir"]),
        "register: truncated frame": ("preprocessing.register", ["--visual", tmp / "reg" /
            "visual", "--ir", tmp / "reg" / "ir", "--out", out / "reg.json"], out, "s1.png"),
        "register: bad --max-side": ("preprocessing.register", ["--visual", scenes / "visual",
            "--ir", scenes / "ir", "--out", out / "reg.json", "--max-side", "abc"], out,
            "--max-side"),
        "calibration: bad corner JSON": ("calibration.__main__", ["--corners", bad["bad.json"],
            "--method", "mei", "--out", out / "calib.json"], out, bad["bad.json"]),
        "calibration: corner JSON missing keys": ("calibration.__main__", ["--corners",
            bad["missing_keys.json"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["missing_keys.json"]),
        "calibration: corner JSON a list": ("calibration.__main__", ["--corners",
            bad["list.json"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["list.json"]),
        "calibration: truncated XML": ("calibration.__main__", ["--corners",
            bad["truncated.xml"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["truncated.xml"]),
        "calibration: XML without points": ("calibration.__main__", ["--corners",
            bad["no_points.xml"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["no_points.xml"]),
        "calibration: JSON points of wrong shape": ("calibration.__main__", ["--corners",
            bad["wrong_shapes.json"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["wrong_shapes.json"]),
        "calibration: JSON NaN points": ("calibration.__main__", ["--corners",
            bad["nan_points.json"], "--method", "dsc", "--out", out / "calib.json"], out,
            bad["nan_points.json"]),
        "calibration: a folder as corner file": ("calibration.__main__", ["--corners",
            bad["folder.png"], "--method", "mei", "--out", out / "calib.json"], out,
            bad["folder.png"]),
        "calibration: empty image folder": ("calibration.__main__", ["--images",
            bad["empty_dir"], "--method", "mei", "--board", "9x6", "--square", "1", "--out", out / "calib.json"],
            out, bad["empty_dir"]),
        "plants18: negative patch size": ("plants18.__main__", ["--out", out, "--patch-size",
            "-4"], out, "patch_size"),
        "plants18: pairs not a number": ("plants18.__main__", ["--out", out, "--train", "x"],
            out, "--train"),
        "check_data: empty folder": ("deepfusenet.data.check_data", ["--data",
            bad["empty_dir"]], out, bad["empty_dir"]),
        "check_data: missing folder": ("deepfusenet.data.check_data", ["--data",
            bad["missing"]], out, bad["missing"]),
        "train: missing data": ("train", ["--data", bad["missing"], "--out", out, "--stages",
            "bottleneck", "--weights", "none"], out, bad["missing"]),
        "train: empty data": ("train", ["--data", bad["empty_dir"], "--out", out, "--stages",
            "bottleneck", "--weights", "none"], out, bad["empty_dir"]),
        "train: --check-data on a file": ("train", ["--check-data", "--data", bad["good.png"]],
            out, bad["good.png"]),
        "train: --image-size 0": ("train", ["--data", scenes, "--out", out, "--image-size", "0",
            "--weights", "none"], out, "--image-size"),
        "train: weights file missing": ("train", ["--data", scenes, "--out", out, "--weights",
            bad["missing"]], out, bad["missing"]),
        "export: missing model": ("export", ["--model", bad["missing"], "--out",
            tmp / "m.onnx"], tmp / "m.onnx", bad["missing"]),
        "export: model not a .keras zip": ("export", ["--model", bad["model.keras"], "--out",
            tmp / "m.onnx"], tmp / "m.onnx", bad["model.keras"]),
        "export: bad --tolerance": ("export", ["--model", bad["model.keras"], "--out",
            tmp / "m.onnx", "--tolerance", "nan"], tmp / "m.onnx", "--tolerance"),
        "runtime: missing model": ("deepfusenet.runtime.vegetation_runtime", ["--model",
            bad["missing"], "--visual", bad["good.png"], "--out", out], out, bad["missing"]),
        "runtime: model not ONNX": ("deepfusenet.runtime.vegetation_runtime", ["--model",
            bad["model.onnx"], "--visual", bad["good.png"], "--out", out], out,
            bad["model.onnx"]),
        "score_omni: missing prediction folder": ("deepfusenet.runtime.score_omni", [
            "--predicted", bad["missing"], "--masks", bad["empty_dir"], "--geometry",
            bad["bad.json"]], out, bad["bad.json"]),
        "compare: missing run": ("deepfusenet.scenes.compare", ["--run", bad["missing"],
            "--scenes", scenes, "--out", out], out, bad["missing"]),
        "compare: missing segmenter": ("deepfusenet.scenes.compare", ["--segmenter",
            bad["missing"], "--scenes", scenes, "--out", out], out, bad["missing"]),
        "scene_masks: missing model": ("deepfusenet.scenes.scene_masks", ["--model",
            bad["missing"], "--scenes", scenes, "--out", out], out, bad["missing"]),
        "scene_masks: model not a .keras zip": ("deepfusenet.scenes.scene_masks", ["--model",
            bad["model.keras"], "--scenes", scenes, "--out", out], out,
            bad["model.keras"].parent / "run.json"),
        "scene_patches: empty scene folder": ("deepfusenet.scenes.scene_patches", ["--scenes",
            bad["empty_dir"], "--out", out, "--window", "16", "--split-fractions",
            "0.6,0.2,0.2"], out, bad["empty_dir"]),
        "scene_patches: truncated frame": ("deepfusenet.scenes.scene_patches", ["--scenes",
            tmp / "reg", "--out", out, "--window", "16", "--split-fractions", "0.6,0.2,0.2"],
            out, tmp / "reg" / "visual" / "s1.png"),
        "check_data: truncated image": ("deepfusenet.data.check_data", ["--data", tmp / "pairs"],
            out, "images/train/grass/a.png"),  # relative to the dataset named
        "train --check-data: truncated image": ("train", ["--check-data", "--data",
            tmp / "pairs"], out, "images/train/grass/a.png"),  # relative to the dataset named
        "scene_patches: window 0": ("deepfusenet.scenes.scene_patches", ["--scenes", scenes,
            "--out", out, "--window", "0", "--split-fractions", "0.6,0.2,0.2"], out,
            "--window"),
        "cwfid_experiment: missing CWFID": ("deepfusenet.scenes.cwfid_experiment", ["--work",
            out, "--cwfid", bad["missing"]], out, bad["missing"]),
    }  # fmt: skip


CASE_NAMES = sorted(_cases(_AnyPath(), Path("/nonexistent-fuzz")))


@pytest.mark.parametrize("case", CASE_NAMES)
def test_every_command_refuses_bad_input_with_exit_2(case, bad, tmp_path, capsys):
    scene_folder(tmp_path / "scenes")
    scene_folder(tmp_path / "reg", visual=bad["truncated.png"].read_bytes())
    pair_folder(tmp_path / "pairs", bad["truncated.png"].read_bytes())
    module, argv, out, named = _cases(bad, tmp_path)[case]
    check_refused(module, argv, out, named, capsys)


# --- the runtime with a valid (tiny, hand-built) ONNX model: broken frames -------------------
@pytest.fixture(scope="module")
def tiny_onnx(tmp_path_factory) -> Path:
    """A valid window-classifier export, 8 x 8 windows (tests/deepfusenet/runtime/test_runtime)."""
    from tests.deepfusenet.runtime.test_runtime import write_colour_model

    return write_colour_model(tmp_path_factory.mktemp("model") / "colour.onnx")


RUNTIME_FRAME_CASES = {
    # case: (visual bytes key or None, ir bytes key or None, what the error says); the broken
    # frame is s1, the second of three, so a runtime writing frame by frame would leave s0's
    "visual 0-byte": ("empty.png", None, "cannot be decoded"),
    "visual truncated PNG": ("truncated.png", None, "no IEND"),
    "visual 100000 x 100000 header": ("huge.png", None, "cannot be decoded"),
    "ir 0-byte": (None, "empty.png", "cannot be decoded"),
    "ir truncated PNG": (None, "truncated.png", "no IEND"),
    "ir NaN/inf float TIFF": (None, "nan_thermal.tiff", "pixel type float32"),
    "ir 16-bit 3-channel": (None, "rgb16.png", "multi-channel thermal frames must be 8-bit"),
    "ir colour photograph": (None, "good.png", "colour photograph"),
    "ir other size": (None, "small.png", "is 32x24 px"),
}


@pytest.mark.parametrize("case", sorted(RUNTIME_FRAME_CASES))
def test_runtime_with_a_valid_model_refuses_a_broken_frame(case, bad, tiny_onnx, tmp_path, capsys):
    visual_key, ir_key, said = RUNTIME_FRAME_CASES[case]
    visual = None if visual_key is None else bad[visual_key].read_bytes()
    ir = None if ir_key is None else bad[ir_key].read_bytes()
    suffix = Path(ir_key or "x.png").suffix
    root = scene_folder(tmp_path / "scenes", visual, ir, ir_name=f"s1{suffix}")
    out = tmp_path / "out" / "masks"
    broken = root / ("visual/s1.png" if visual_key else f"ir/s1{suffix}")
    err = check_refused("deepfusenet.runtime.vegetation_runtime", ["--model", tiny_onnx,
                        "--visual", root / "visual", "--thermal", root / "ir", "--out", out],
                        tmp_path / "out", broken, capsys)  # fmt: skip
    assert said in err
    if ir_key == "small.png":  # both frames of the pair named
        assert str(root / "visual" / "s1.png") in err


def test_runtime_refuses_a_folder_where_a_frame_is_expected(bad, tiny_onnx, tmp_path, capsys):
    out = tmp_path / "out"
    err = check_refused("deepfusenet.runtime.vegetation_runtime", ["--model", tiny_onnx,
                        "--visual", bad["folder.png"], "--thermal", bad["good.png"], "--out",
                        out], out, bad["folder.png"], capsys)  # fmt: skip
    assert "both be files or both be folders" in err
    root = scene_folder(tmp_path / "scenes")
    (root / "visual" / "s1.png").unlink()
    (root / "visual" / "s1.png").mkdir()  # a folder named like the frame in a folder of frames
    err = check_refused("deepfusenet.runtime.vegetation_runtime", ["--model", tiny_onnx,
                        "--visual", root / "visual", "--thermal", root / "ir", "--out", out],
                        out, root / "visual", capsys)  # fmt: skip
    assert "s1.png" in err


def test_runtime_refuses_an_out_that_is_a_file(tiny_onnx, tmp_path, capsys):
    root = scene_folder(tmp_path / "scenes")
    out = tmp_path / "out"
    out.write_bytes(b"not a folder")
    err = check_refused("deepfusenet.runtime.vegetation_runtime", ["--model", tiny_onnx,
                        "--visual", root / "visual", "--thermal", root / "ir", "--out", out],
                        tmp_path, out, capsys)  # fmt: skip
    assert "is a file" in err and out.read_bytes() == b"not a folder"


def test_runtime_refusal_leaves_an_earlier_runs_masks_as_they_were(bad, tiny_onnx, tmp_path,
                                                                   capsys):  # fmt: skip
    root = scene_folder(tmp_path / "scenes", ir=bad["truncated.png"].read_bytes())
    out = tmp_path / "out"
    argv = ["--model", tiny_onnx, "--visual", root / "visual", "--thermal", root / "ir", "--out",
            out]  # fmt: skip
    out.mkdir()
    (out / "s0_mask.png").write_bytes(b"an earlier run's mask")
    check_refused("deepfusenet.runtime.vegetation_runtime", argv, out, root / "ir" / "s1.png",
                  capsys)  # fmt: skip
    assert (out / "s0_mask.png").read_bytes() == b"an earlier run's mask"
    cv2.imwrite(str(root / "ir" / "s1.png"), np.full((48, 64), 170, np.uint8))  # repaired
    assert _call("deepfusenet.runtime.vegetation_runtime", [str(a) for a in argv]) == 0
    assert sorted(p.name for p in out.iterdir()) == sorted(
        [f"s{i}_{kind}.png" for i in range(3) for kind in ("mask", "overlay")]
        + ["timing.csv", "timing.json"]
    )  # the staging folder is gone, every frame's files moved in
    assert cv2.imread(str(out / "s0_mask.png"), cv2.IMREAD_UNCHANGED).shape == (48, 64)
