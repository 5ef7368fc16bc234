"""Staged outputs: merged into --out on success, --out left byte for byte as it was on failure."""

from __future__ import annotations

import os

import pytest

from preprocessing.atomic_io import NEW_FILE_MODE, write_text_atomic
from preprocessing.staged_outputs import STAGING_PREFIX, staged_outputs


def _snapshot(folder):
    """Every entry under ``folder``: relative path -> file bytes and mode, or 'folder'."""
    return {
        str(path.relative_to(folder)): "folder"
        if path.is_dir()
        else (path.read_bytes(), path.stat().st_mode)
        for path in sorted(folder.rglob("*"))
    }


def _earlier_run(out):
    (out / "masks" / "mndvi").mkdir(parents=True)
    (out / "masks" / "mndvi" / "s0.png").write_bytes(b"an earlier run's mask")
    (out / "notes.txt").write_text("kept")
    return _snapshot(out)


@pytest.mark.parametrize("error", [RuntimeError("frame 2 is broken"), KeyboardInterrupt()])
def test_a_failure_leaves_an_existing_out_byte_identical(tmp_path, error):
    out = tmp_path / "out"
    before = _earlier_run(out)
    with pytest.raises(type(error)):
        with staged_outputs(out) as staging:
            write_text_atomic(staging / "masks" / "mndvi" / "s0.png", "this run's s0")  # same name
            write_text_atomic(staging / "masks" / "trf" / "s0.png", "new folder")
            raise error
    assert _snapshot(out) == before  # no staging folder left either


@pytest.mark.parametrize("error", [ValueError("bad input"), KeyboardInterrupt()])
def test_a_failure_removes_the_out_and_parents_it_created(tmp_path, error):
    out = tmp_path / "new" / "deeper" / "out"
    with pytest.raises(type(error)):
        with staged_outputs(out) as staging:
            assert staging.parent == out and staging.name.startswith(STAGING_PREFIX)
            write_text_atomic(staging / "a" / "b.txt", "x")
            raise error
    assert list(tmp_path.iterdir()) == []


def test_success_merges_nested_files_and_keeps_unrelated_ones(tmp_path):
    out = tmp_path / "out"
    _earlier_run(out)
    with staged_outputs(out) as staging:
        write_text_atomic(staging / "masks" / "mndvi" / "s1.png", "s1")
        write_text_atomic(staging / "masks" / "mndvi" / "s0.png", "this run's s0")
        write_text_atomic(staging / "plots" / "histograms" / "s1.png", "plot")
        write_text_atomic(staging / "thresholds.json", "{}\n")
        (staging / "empty").mkdir()
        assert not (out / "thresholds.json").exists()  # nothing is visible before the end
    after = _snapshot(out)
    assert sorted(after) == [
        "empty",
        "masks",
        "masks/mndvi",
        "masks/mndvi/s0.png",
        "masks/mndvi/s1.png",
        "notes.txt",
        "plots",
        "plots/histograms",
        "plots/histograms/s1.png",
        "thresholds.json",
    ]  # the staging folder is gone
    assert after["notes.txt"][0] == b"kept"
    assert after["masks/mndvi/s0.png"][0] == b"this run's s0"  # replaced, as a direct write would
    assert after["plots/histograms/s1.png"] == (b"plot", 0o100000 | NEW_FILE_MODE)


def test_a_new_out_is_created_with_its_parents(tmp_path):
    out = tmp_path / "a" / "out"
    with staged_outputs(out) as staging:
        (staging / "x.txt").write_text("x")
    assert _snapshot(tmp_path / "a") == {
        "out": "folder",
        "out/x.txt": (b"x", (out / "x.txt").stat().st_mode),
    }


def test_a_name_clash_is_refused_naming_it_and_nothing_moves_in(tmp_path):
    out = tmp_path / "out"
    _earlier_run(out)
    (out / "plots").write_text("a file where this run writes a folder")
    (out / "thresholds.json").mkdir()  # a folder where this run writes a file
    before = _snapshot(out)
    with pytest.raises(FileExistsError) as caught:
        with staged_outputs(out) as staging:
            write_text_atomic(staging / "masks" / "mndvi" / "s1.png", "would be fine alone")
            write_text_atomic(staging / "plots" / "roc.png", "roc")
            write_text_atomic(staging / "thresholds.json", "{}")
    message = str(caught.value)
    assert "2 output(s) clash" in message and "Nothing was moved in" in message
    assert f"{out / 'plots'} is a file but this run writes the folder plots" in message
    assert f"{out / 'thresholds.json'} is a folder but this run writes the file" in message
    assert _snapshot(out) == before


def test_an_out_that_is_a_file_is_refused(tmp_path):
    out = tmp_path / "out.png"
    out.write_bytes(b"not a folder")
    with pytest.raises(FileExistsError, match=r"out\.png is a file; give a folder"):
        with staged_outputs(out):
            pytest.fail("the body must not run")
    assert out.read_bytes() == b"not a folder"


def test_a_link_is_moved_as_a_link(tmp_path):
    out = tmp_path / "out"
    target = tmp_path / "elsewhere"
    target.mkdir()
    with staged_outputs(out) as staging:
        os.symlink(target, staging / "latest")
    assert (out / "latest").is_symlink() and os.readlink(out / "latest") == str(target)
