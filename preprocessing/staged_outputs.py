"""Staged outputs: a command writes into a hidden folder, merged into ``--out`` only on success.

A command that writes many files (masks, overlays, plots, JSON) and fails midway (a bad frame, a
refused input, Ctrl-C) must leave its output folder as it was: no masks of the frames before the
failure, and earlier runs' files (which ``--out`` may hold) neither removed nor overwritten.
:func:`staged_outputs` gives the command a staging folder inside ``--out`` (same file system,
so every move is a rename) and merges the staged tree into ``--out`` file by file with
``os.replace`` only once the ``with`` body has ended without error; each file appears whole or
not at all, as with :mod:`preprocessing.atomic_io`.

Unlike :func:`preprocessing.scene_io.staged_folder`, which replaces a whole folder by renaming
the staged one onto it, this adds files to a folder that may already hold others.

NumPy-free and TensorFlow-free: ``preprocessing``'s command line and the robot runtime use it.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

STAGING_PREFIX = ".partial-"

# How many clashes the error message spells out before it only counts the rest.
_CLASHES_NAMED = 5


@contextmanager
def staged_outputs(out: str | Path) -> Iterator[Path]:
    """Yield a hidden folder inside ``out`` to write; on success merge its tree into ``out``.

    Parameters
    ----------
    out : str or Path
        The output folder (``--out``). Missing, it is created with its missing parents; it may
        already hold other files, which are kept.

    Yields
    ------
    Path
        An empty staging folder ``out/.partial-<random>``; write the outputs under it with the
        relative paths they should have under ``out`` (subfolders allowed).

    Raises
    ------
    FileExistsError
        ``out`` is a file; or, at the merge, a staged file whose name is a folder in ``out`` or
        a staged folder whose name is a file there (every clash named). Nothing is moved in
        then: the clash is found before the first file moves, and the staged outputs are
        discarded.

    Notes
    -----
    On success the staged folders are made in ``out`` where missing, then each staged file is
    moved onto its place with ``os.replace``: atomic per file, and a file of the same name
    (an earlier run's output) is replaced, as a direct write would replace it. When the ``with``
    body raises (any exception, ``KeyboardInterrupt`` included) nothing is moved in: the staging
    folder is removed, and with it every folder this call created (``out`` and its parents when
    they were missing), so ``out`` is left as it was, byte for byte; the exception propagates.
    An ``OSError`` during the merge itself (a full disk, a clash made meanwhile by another
    process) leaves the files moved in so far, each whole.

    Examples
    --------
    >>> with staged_outputs(args.out) as staging:  # doctest: +SKIP
    ...     write_png(staging / "masks" / "mndvi" / "s1.png", mask)
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"output folder {out} is a file; give a folder (or a new name)")
    created = next((path for path in (*reversed(out.parents), out) if not path.exists()), None)
    out.mkdir(parents=True, exist_ok=True)
    staging = Path(tempfile.mkdtemp(prefix=STAGING_PREFIX, dir=out))
    try:
        yield staging
        merge_tree(staging, out)
    except BaseException:
        if created is not None:
            shutil.rmtree(created, ignore_errors=True)
        raise
    finally:
        shutil.rmtree(staging, ignore_errors=True)


def merge_tree(staging: Path, out: Path) -> None:
    """Move every file under ``staging`` to the same relative path under ``out``.

    Parameters
    ----------
    staging : Path
        The folder whose tree is moved (it is left with its empty folders).
    out : Path
        An existing folder on the same file system; its other files are kept, files of the same
        names are replaced.

    Raises
    ------
    FileExistsError
        A staged file's name is a folder in ``out``, or a staged folder's name is a file there;
        raised before anything is moved, naming every clash.
    """
    entries = sorted(staging.rglob("*"))
    folders = [path.relative_to(staging) for path in entries if _is_real_folder(path)]
    files = [path.relative_to(staging) for path in entries if not _is_real_folder(path)]
    clashes = [
        f"{out / name} is a file but this run writes the folder {name}"
        for name in folders
        if (out / name).exists() and not (out / name).is_dir()
    ] + [
        f"{out / name} is a folder but this run writes the file {name}"
        for name in files
        if _is_real_folder(out / name)
    ]
    if clashes:
        named = "; ".join(clashes[:_CLASHES_NAMED])
        more = len(clashes) - _CLASHES_NAMED
        raise FileExistsError(
            f"{len(clashes)} output(s) clash with what {out} holds: {named}"
            + (f"; and {more} more" if more > 0 else "")
            + ". Nothing was moved in and the new outputs were discarded; move those aside or "
            "give another output folder"
        )
    for name in folders:
        (out / name).mkdir(exist_ok=True)
    for name in files:
        os.replace(staging / name, out / name)


def _is_real_folder(path: Path) -> bool:
    # A link is moved as a link (os.replace renames the link itself), never entered.
    return path.is_dir() and not path.is_symlink()
