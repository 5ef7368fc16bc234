"""Atomic file writes: a temporary file in the destination's folder, then ``os.replace``.

A reader (or a crash) never sees a half-written file: either the old file stays in place, or the
complete new one does. The temporary file lives in the same folder as the destination (so the
rename never crosses a file system) and ends in the destination's suffix, so writers that choose
their format from the name (``np.save`` adds ``.npy`` otherwise, ``model.save`` wants ``.keras``,
``figure.savefig`` and ``cv2.imwrite`` pick the format from the extension) work on it unchanged.

NumPy-free and TensorFlow-free: ``preprocessing``, ``calibration`` and the robot runtime import it.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any


def _new_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


# The mode ``open()`` gives a new file; the final file gets it, not the temporary's 0600.
NEW_FILE_MODE = _new_file_mode()


def temporary_sibling(path: Path) -> Path:
    """Create an empty temporary file beside ``path`` ending in ``path``'s suffix.

    Parameters
    ----------
    path : Path
        The destination; its parent folder must exist.

    Returns
    -------
    Path
        ``<folder>/.<name>.<random>.tmp<suffix>`` (hidden, mode 0600, already created, so no other
        writer can pick the same name).
    """
    handle, temporary = tempfile.mkstemp(
        prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
    )
    os.close(handle)
    return Path(temporary)


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path to write; on success move it onto ``path``, on error remove it.

    Parameters
    ----------
    path : str or Path
        The destination file. Missing parent folders are created.

    Yields
    ------
    Path
        An existing empty file in the same folder with the same suffix as ``path``. Write it by
        name (``np.save(temp, ...)``, ``model.save(temp)``, ``figure.savefig(temp)``); it may be
        overwritten or replaced by the writer.

    Notes
    -----
    The file placed at ``path`` has the mode a plain ``open()`` would give it (0666 less the
    umask). When the ``with`` body raises (any exception, ``KeyboardInterrupt`` included), the temporary
    file is removed, ``path`` is left as it was, and the exception propagates.

    Examples
    --------
    >>> with atomic_path(out / "features.npy") as temp:  # doctest: +SKIP
    ...     np.save(temp, features)
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    temporary = temporary_sibling(path)
    try:
        yield temporary
        os.chmod(temporary, NEW_FILE_MODE)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (missing parent folders are created).

    Parameters
    ----------
    path : str or Path
        Destination file.
    data : bytes
        The whole content (e.g. ``cv2.imencode(".png", image)[1].tobytes()``).

    Returns
    -------
    Path
        ``path``.
    """
    path = Path(path)
    with atomic_path(path) as temporary:
        temporary.write_bytes(data)
    return path


def write_text_atomic(path: str | Path, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (missing parent folders are created).

    Parameters
    ----------
    path : str or Path
        Destination file.
    text : str
        The whole content, written as is (no newline is added).
    encoding : str
        Text encoding, UTF-8 by default.

    Returns
    -------
    Path
        ``path``.
    """
    return write_bytes_atomic(path, text.encode(encoding))


def write_json_atomic(path: str | Path, obj: Any, **dumps_kwargs: Any) -> Path:
    """Write ``json.dumps(obj, **dumps_kwargs)`` plus a final newline to ``path`` atomically.

    Parameters
    ----------
    path : str or Path
        Destination file (UTF-8).
    obj : Any
        What to serialise. It is serialised before any file is touched, so an object that
        ``json`` cannot encode leaves no temporary file and the old ``path`` intact.
    **dumps_kwargs
        Passed to :func:`json.dumps` (``indent``, ``sort_keys``, ``default``, ``allow_nan``...).

    Returns
    -------
    Path
        ``path``.
    """
    return write_text_atomic(path, json.dumps(obj, **dumps_kwargs) + "\n")
