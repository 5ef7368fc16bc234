"""Atomic writes: the new content appears whole, a failure keeps the old file and no temp."""

import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from preprocessing.atomic_io import (
    atomic_path,
    write_bytes_atomic,
    write_json_atomic,
    write_text_atomic,
)


def _names(folder):
    return sorted(p.name for p in folder.iterdir())


def test_bytes_text_json_written_and_parents_created(tmp_path):
    target = tmp_path / "a" / "b" / "data.bin"
    assert write_bytes_atomic(target, b"\x00\x01") == target
    assert target.read_bytes() == b"\x00\x01"
    assert write_text_atomic(tmp_path / "t.txt", "héllo") == tmp_path / "t.txt"
    assert (tmp_path / "t.txt").read_bytes() == "héllo".encode()
    write_json_atomic(tmp_path / "j.json", {"b": 1, "a": [1.5]}, indent=2, sort_keys=True)
    text = (tmp_path / "j.json").read_text()
    assert text == '{\n  "a": [\n    1.5\n  ],\n  "b": 1\n}\n'
    assert _names(tmp_path) == ["a", "j.json", "t.txt"]
    assert _names(target.parent) == ["data.bin"]


def test_overwrite_replaces_content(tmp_path):
    target = tmp_path / "x.txt"
    target.write_text("old")
    write_text_atomic(target, "new")
    assert target.read_text() == "new"
    assert _names(tmp_path) == ["x.txt"]


def test_failure_in_body_keeps_old_file_and_removes_temp(tmp_path):
    target = tmp_path / "x.txt"
    target.write_text("old")
    seen = []
    with pytest.raises(RuntimeError, match="boom"):
        with atomic_path(target) as temporary:
            seen.append(temporary)
            temporary.write_text("half-writ")
            raise RuntimeError("boom")
    assert target.read_text() == "old"
    assert not seen[0].exists()
    assert _names(tmp_path) == ["x.txt"]


def test_keyboard_interrupt_also_cleans_up(tmp_path):
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(tmp_path / "y.bin") as temporary:
            temporary.write_bytes(b"partial")
            raise KeyboardInterrupt
    assert _names(tmp_path) == []


def test_unserialisable_json_touches_nothing(tmp_path):
    target = tmp_path / "j.json"
    target.write_text("{}\n")
    with pytest.raises(TypeError, match="not JSON serializable"):
        write_json_atomic(target, {"x": object()})
    with pytest.raises(ValueError, match="Out of range float"):
        write_json_atomic(target, {"x": float("nan")}, allow_nan=False)
    assert target.read_text() == "{}\n"
    assert _names(tmp_path) == ["j.json"]


def test_temp_is_hidden_sibling_with_same_suffix(tmp_path):
    with atomic_path(tmp_path / "model.weights.keras") as temporary:
        assert temporary.parent == tmp_path
        assert temporary.name.startswith(".model.weights.keras.")
        assert temporary.suffix == ".keras"
        assert temporary.exists()
        temporary.write_bytes(b"k")
    with atomic_path(tmp_path / "noext") as temporary:
        assert temporary.name.endswith(".tmp")
        temporary.write_bytes(b"n")
    assert _names(tmp_path) == ["model.weights.keras", "noext"]


def test_suffix_driven_writers_work_on_the_temp(tmp_path):
    array = np.arange(6, dtype=np.float32).reshape(2, 3)
    with atomic_path(tmp_path / "a.npy") as temporary:
        np.save(temporary, array)  # np.save would append .npy to a name without it
    np.testing.assert_array_equal(np.load(tmp_path / "a.npy"), array)
    image = np.zeros((4, 5, 3), dtype=np.uint8)
    image[1, 2] = (10, 20, 30)
    with atomic_path(tmp_path / "i.png") as temporary:
        assert cv2.imwrite(str(temporary), image)  # format chosen by the extension
    np.testing.assert_array_equal(cv2.imread(str(tmp_path / "i.png")), image)
    assert _names(tmp_path) == ["a.npy", "i.png"]


def test_module_imports_nothing_heavy():
    code = (
        "import sys, preprocessing.atomic_io; "
        "heavy = [m for m in ('numpy', 'tensorflow', 'keras', 'cv2') if m in sys.modules]; "
        "print(heavy)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout.replace("'", '"')) == []


def test_the_written_file_gets_the_mode_of_a_plain_open_not_the_private_temporary(tmp_path):
    plain = tmp_path / "plain.bin"
    plain.write_bytes(b"x")
    atomic = write_bytes_atomic(tmp_path / "atomic.bin", b"x")
    assert (atomic.stat().st_mode & 0o777) == (plain.stat().st_mode & 0o777)
    assert (atomic.stat().st_mode & 0o777) != 0o600 or (plain.stat().st_mode & 0o777) == 0o600
