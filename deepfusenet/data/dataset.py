"""Discovering and validating a paired (visual + thermal) dataset in the plants18 layout.

Layout (the dissertation's ``plants18``)::

    ROOT/images/{train,val,test}/<class>/<name>.<ext>      colour patches
    ROOT/IRimages/{train,val,test}/<class>/<name>.<ext>    thermal patches

A pair is the same split, class and file stem in both trees (extensions may differ, e.g.
``images/train/grass/017.jpg`` with ``IRimages/train/grass/017.png``). Classes are the class
folders, sorted alphabetically; a pair's label is its class's index in that list.

Rules that ``discover`` enforces (every violation is collected, then all are reported together in
one ``DatasetError`` naming the files, relative to the root):

- ``images/`` and ``IRimages/`` exist; ``train`` and ``test`` splits are required (training and
  its held-out metrics), ``val`` is optional but, if present, must be present in both trees;
  any other folder at the split level is reported (e.g. a misspelt ``Train`` or ``validation``);
- both trees have the same class folders in every split, and every split has every class; no
  class folder of a split is empty;
- every image has a partner with the same stem in the other tree; two images with the same stem
  in one folder are ambiguous;
- every image is readable, complete and of a supported kind (checked from its header and end
  markers; ``decode=True`` also decodes every file with the pipeline's own readers, which is what
  ``check_data`` does):

  * visual: 8-bit grey, grey + alpha, RGB, RGBA, palette, CMYK JPEG, and 16-bit grey or colour
    PNG/TIFF (scaled to 8 bits by ``image_io.read_visual``). Refused: bilevel (1-bit) and
    floating-point or 32-bit integer images.
  * thermal: 8-bit grey (+ alpha), 8-bit RGB(A) whose channels are equal (RGB-encoded grey;
    checked when decoding), palette images whose palette is grey, 16-bit grey PNG/TIFF
    (radiometric). Refused: false-colour palettes, 16-bit colour, bilevel, floating-point,
    32-bit and CMYK images, since none of them encodes temperature as
    ``image_io.normalise_thermal`` expects.

Files that are not images (``.DS_Store``, ``Thumbs.db``, ``notes.txt``, anything whose suffix is
not in ``image_io.IMAGE_SUFFIXES``) and hidden or ``__MACOSX`` folders are ignored.

Discovery reads every file's bytes but decodes only headers (fast on large sets); a file whose
pixel data is corrupt inside a complete-looking file is found by ``discover(root, decode=True)``.

NumPy/Pillow/OpenCV only: no TensorFlow here.
"""

from __future__ import annotations

import hashlib
import io
import os
from collections.abc import Callable, Iterable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

from PIL import Image, UnidentifiedImageError

from preprocessing import image_io

VISUAL_TREE = "images"
THERMAL_TREE = "IRimages"
TREES = (VISUAL_TREE, THERMAL_TREE)
REQUIRED_SPLITS = ("train", "test")
OPTIONAL_SPLITS = ("val",)
SPLITS = ("train", "val", "test")
IGNORED_FOLDERS = frozenset({"__MACOSX"})

_SIXTEEN_BIT_MODES = frozenset({"I;16", "I;16B", "I;16L", "I;16N"})
_VISUAL_MODES = frozenset({"L", "LA", "RGB", "RGBA", "P", "PA", "CMYK", "YCbCr"})
_THERMAL_MODES = frozenset({"L", "LA", "RGB", "RGBA", "P", "PA"})
_SUPPORTED_FORMATS = frozenset({"PNG", "JPEG", "BMP", "TIFF"})


class DatasetError(ValueError):
    """A dataset folder that cannot be used; ``problems`` lists every reason, naming files."""

    def __init__(self, root: Path, problems: list[str]):
        self.root = Path(root)
        self.problems = list(problems)
        lines = "\n".join(f"  - {problem}" for problem in self.problems)
        super().__init__(
            f"dataset {self.root} has {len(self.problems)} problem(s) "
            f"(paths relative to the root; layout: images/<split>/<class>/<name> and "
            f"IRimages/<split>/<class>/<name>):\n{lines}"
        )


@dataclass(frozen=True)
class Pair:
    """One visual patch and its thermal partner.

    ``visual`` and ``thermal`` are absolute paths; ``label`` is the index of ``class_name`` in the
    dataset's sorted ``classes``.
    """

    visual: Path
    thermal: Path
    label: int
    class_name: str


@dataclass(frozen=True)
class PairedDataset:
    """Classes (sorted) and the pairs of each split present (``train``, ``test``, maybe ``val``)."""

    root: Path
    classes: list[str]
    splits: dict[str, list[Pair]]

    def counts(self) -> dict[str, dict[str, int]]:
        """Pairs per split and per class: ``{split: {class_name: n}}``."""
        return {
            split: {name: sum(p.class_name == name for p in pairs) for name in self.classes}
            for split, pairs in self.splits.items()
        }


@dataclass(frozen=True)
class ImageInfo:
    """What a file's header says: size in pixels, Pillow mode, stored bits per sample, format."""

    width: int
    height: int
    mode: str
    bit_depth: int
    format: str
    grey_palette: bool | None = None

    def thermal_kind(self) -> str:
        """How a thermal file encodes temperature, e.g. ``"16-bit grey"`` (for summaries)."""
        if self.bit_depth == 16:
            return "16-bit grey"
        if self.mode in ("RGB", "RGBA"):
            return "8-bit RGB-encoded grey"
        if self.mode in ("P", "PA"):
            return "8-bit grey palette"
        return "8-bit grey"


@dataclass
class ScanReport:
    """Result of ``scan``: the dataset (None when the layout is unusable), problems, file infos."""

    root: Path
    dataset: PairedDataset | None
    problems: list[str] = field(default_factory=list)
    infos: dict[Path, ImageInfo] = field(default_factory=dict)


def discover(root: str | Path, *, decode: bool = False) -> PairedDataset:
    """Find the classes and pairs of a plants18-layout dataset, validating it (module docstring).

    Parameters
    ----------
    root : folder holding ``images/`` and ``IRimages/``
    decode : also decode every image with ``image_io.read_visual`` / ``read_thermal`` (slow on
        large sets; finds corrupt pixel data and false-colour RGB thermal frames)

    Returns
    -------
    PairedDataset with every split present; pairs sorted by class then file name.

    Raises
    ------
    DatasetError
        Listing every problem found, naming the files.
    """
    report = scan(root, decode=decode)
    if report.problems or report.dataset is None:
        raise DatasetError(report.root, report.problems or ["no dataset found"])
    return report.dataset


def scan(root: str | Path, *, decode: bool = False) -> ScanReport:
    """Like ``discover`` but returns the problems (and each file's header info) instead of raising.

    ``report.dataset`` holds the pairs that could be formed even when there are problems, or is
    None when the two trees are missing.
    """
    root = Path(root).resolve()
    report = ScanReport(root=root, dataset=None)
    if not root.is_dir():
        report.problems.append(
            f"{root} is not a folder; pass the folder that holds images/ and IRimages/"
        )
        return report
    missing = [tree for tree in TREES if not (root / tree).is_dir()]
    for tree in missing:
        report.problems.append(f"{tree}/ is missing (expected {tree}/<split>/<class>/<files>)")
    if missing:
        return report

    splits = _find_splits(root, report.problems)
    classes = _find_classes(root, splits, report.problems)
    label_of = {name: index for index, name in enumerate(classes)}
    pairs_by_split: dict[str, list[Pair]] = {}
    for split in splits:
        pairs: list[Pair] = []
        for class_name in classes:
            folders = [root / tree / split / class_name for tree in TREES]
            if not all(folder.is_dir() for folder in folders):
                continue  # reported by _find_classes
            pairs.extend(
                _pair_folder(root, folders[0], folders[1], label_of[class_name], report.problems)
            )
        if not pairs and classes:
            report.problems.append(f"split '{split}' has no pairs")
        pairs_by_split[split] = pairs

    every_pair = [pair for pairs in pairs_by_split.values() for pair in pairs]
    _inspect_files(root, every_pair, decode, report)
    report.dataset = PairedDataset(root=root, classes=classes, splits=pairs_by_split)
    return report


def fingerprint(ds: PairedDataset) -> str:
    """A stable 16-hex-digit hash of the dataset's files (relative paths, sizes, mtimes) and labels.

    Equal for the same files regardless of where the tree was found from (the root's own path is
    not hashed); changes when any file is added, removed, renamed, rewritten or relabelled. Used
    to key feature caches.
    """
    digest = hashlib.sha256()
    digest.update("\n".join(ds.classes).encode())
    for split in sorted(ds.splits):
        for pair in sorted(ds.splits[split], key=lambda p: (str(p.visual), str(p.thermal))):
            for path in (pair.visual, pair.thermal):
                stat = path.stat()
                relative = path.relative_to(ds.root).as_posix()
                digest.update(f"\n{split}|{pair.label}|{relative}|{stat.st_size}|".encode())
                digest.update(str(stat.st_mtime_ns).encode())
    return digest.hexdigest()[:16]


def inspect_image(path: str | Path, stream: str) -> ImageInfo:
    """Read an image's header and check it is complete and of a kind ``stream`` accepts.

    Parameters
    ----------
    path : image file
    stream : ``"visual"`` or ``"thermal"``

    Returns
    -------
    ImageInfo

    Raises
    ------
    ValueError
        Unreadable, truncated, empty, or an unsupported kind (module docstring), naming the file.
    """
    if stream not in ("visual", "thermal"):
        raise ValueError(f"stream must be 'visual' or 'thermal', got {stream!r}")
    path = Path(path)
    data = path.read_bytes()
    if not data:
        raise ValueError(f"{path} is empty (0 bytes)")
    try:
        with Image.open(io.BytesIO(data)) as image:
            info = _header_info(image, data)
    except UnidentifiedImageError as error:
        raise ValueError(
            f"{path} cannot be read as an image (no PNG, JPEG, BMP or TIFF header found); "
            "re-export it or remove it"
        ) from error
    except (OSError, SyntaxError) as error:
        raise ValueError(
            f"{path} cannot be read as an image ({error}); re-export it or remove it"
        ) from error
    if info.format not in _SUPPORTED_FORMATS:
        raise ValueError(
            f"{path} is a {info.format} file; supported formats are PNG, JPEG, BMP, TIFF"
        )
    truncation = image_io.find_truncation(data) or _container_truncation(info, data)
    if truncation is not None:
        raise ValueError(f"{path}: {truncation}; re-export it or remove it")
    reason = _unsupported_reason(info, stream)
    if reason is not None:
        raise ValueError(f"{path}: {reason}")
    return info


def _header_info(image: Image.Image, data: bytes) -> ImageInfo:
    bit_depth = 16 if image.mode in _SIXTEEN_BIT_MODES else 8
    if image.format == "PNG" and len(data) > 24:
        bit_depth = data[24]  # IHDR bit depth: Pillow reports 16-bit colour PNGs as mode RGB
    elif image.format == "TIFF":
        bits = image.tag_v2.get(258, (8,))
        bit_depth = int(bits[0] if isinstance(bits, tuple) else bits)
    grey_palette = None
    if image.mode in ("P", "PA"):
        palette = image.getpalette() or []
        triples = [palette[i : i + 3] for i in range(0, len(palette) - 2, 3)]
        spread = max((max(t) - min(t) for t in triples), default=0)
        grey_palette = spread <= image_io.RGB_GREY_TOLERANCE
    width, height = image.size
    return ImageInfo(width, height, image.mode, bit_depth, str(image.format), grey_palette)


def _container_truncation(info: ImageInfo, data: bytes) -> str | None:
    """Truncation checks for TIFF (strips past the end) and BMP (shorter than its header says)."""
    if info.format == "TIFF":
        with Image.open(io.BytesIO(data)) as image:
            offsets = image.tag_v2.get(273) or image.tag_v2.get(324)
            counts = image.tag_v2.get(279) or image.tag_v2.get(325)
        if offsets and counts:
            end = max(int(o) + int(c) for o, c in zip(offsets, counts, strict=False))
            if end > len(data):
                return (
                    f"TIFF pixel data ends at byte {end} but the file has {len(data)} (truncated)"
                )
    elif info.format == "BMP" and len(data) >= 6:
        declared = int.from_bytes(data[2:6], "little")
        if declared and declared > len(data):
            return f"BMP header declares {declared} bytes but the file has {len(data)} (truncated)"
    return None


def _unsupported_reason(info: ImageInfo, stream: str) -> str | None:
    if info.mode == "1":
        return "bilevel (1-bit) images are not supported; save 8-bit grey or colour"
    if info.mode in ("F", "I") and info.bit_depth != 16:
        return (
            f"{info.bit_depth}-bit {'floating-point' if info.mode == 'F' else 'integer'} images "
            "are not supported; save 8-bit, or 16-bit integer PNG/TIFF"
        )
    if stream == "visual":
        if info.mode not in _VISUAL_MODES and info.mode not in _SIXTEEN_BIT_MODES:
            return f"visual image mode {info.mode} is not supported"
        return None
    if info.bit_depth == 16 and info.mode not in _SIXTEEN_BIT_MODES:
        return (
            f"16-bit {info.mode} thermal image: 16-bit thermal must be single-channel "
            "(radiometric grey); colour does not encode temperature"
        )
    if info.mode in ("P", "PA") and not info.grey_palette:
        return (
            "thermal image uses a false-colour palette, which does not encode temperature; save "
            "the camera's 8-bit grey or 16-bit radiometric output"
        )
    if info.mode not in _THERMAL_MODES and info.mode not in _SIXTEEN_BIT_MODES:
        return f"thermal image mode {info.mode} is not supported (use grey 8-bit or 16-bit)"
    return None


def _is_ignored_folder(name: str) -> bool:
    return name.startswith(".") or name in IGNORED_FOLDERS


def _subfolders(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.is_dir() and not _is_ignored_folder(p.name))


def _stray_images(root: Path, folder: Path, problems: list[str]) -> None:
    """Images lying where only folders belong (tree or split level) are reported."""
    for path in sorted(folder.iterdir()):
        if path.is_file() and image_io.is_image_file(path):
            problems.append(
                f"{_rel(root, path)} is outside any class folder; move it into "
                f"{_rel(root, folder)}/<split>/<class>/ or remove it"
            )


def _find_splits(root: Path, problems: list[str]) -> list[str]:
    found = {tree: _subfolders(root / tree) for tree in TREES}
    for tree in TREES:
        _stray_images(root, root / tree, problems)
        for name in found[tree]:
            if name not in SPLITS:
                problems.append(f"{tree}/{name}/ is not a split folder (expected train, val, test)")
    splits = []
    for split in SPLITS:
        present = [tree for tree in TREES if split in found[tree]]
        if len(present) == 1:
            other = THERMAL_TREE if present[0] == VISUAL_TREE else VISUAL_TREE
            problems.append(f"{present[0]}/{split}/ exists but {other}/{split}/ does not")
        elif not present and split in REQUIRED_SPLITS:
            problems.append(
                f"split '{split}' is missing: create images/{split}/ and IRimages/{split}/ "
                f"(required splits: {', '.join(REQUIRED_SPLITS)}; optional: "
                f"{', '.join(OPTIONAL_SPLITS)})"
            )
        if len(present) == 2:
            splits.append(split)
    return splits


def _find_classes(root: Path, splits: list[str], problems: list[str]) -> list[str]:
    folders = {
        (tree, split): set(_subfolders(root / tree / split)) for tree in TREES for split in splits
    }
    for (tree, split), names in folders.items():
        _stray_images(root, root / tree / split, problems)
        if not names:
            problems.append(f"{tree}/{split}/ has no class folders")
    classes = sorted(set().union(*folders.values())) if folders else []
    for split in splits:
        for name in classes:
            missing = [tree for tree in TREES if name not in folders[(tree, split)]]
            if missing == [VISUAL_TREE] or missing == [THERMAL_TREE]:
                present = THERMAL_TREE if missing == [VISUAL_TREE] else VISUAL_TREE
                problems.append(
                    f"class folder {present}/{split}/{name}/ has no counterpart "
                    f"{missing[0]}/{split}/{name}/ (the two trees must have the same classes)"
                )
            elif missing:
                problems.append(
                    f"class '{name}' is missing from split '{split}' (no images/{split}/{name}/ "
                    f"nor IRimages/{split}/{name}/); every split needs every class"
                )
    return classes


def _images_by_stem(root: Path, folder: Path, problems: list[str]) -> dict[str, Path]:
    for name in _subfolders(folder):
        problems.append(
            f"{_rel(root, folder / name)}/ is a folder inside a class folder (not read)"
        )
    by_stem, duplicates = image_io.images_by_stem(folder)  # .DS_Store, Thumbs.db, notes: ignored
    for kept, skipped in duplicates:
        problems.append(
            f"{_rel(root, kept)} and {_rel(root, skipped)} share the stem "
            f"'{kept.stem}'; the pair is ambiguous, keep one"
        )
    return by_stem


def _pair_folder(
    root: Path, visual_folder: Path, thermal_folder: Path, label: int, problems: list[str]
) -> list[Pair]:
    visuals = _images_by_stem(root, visual_folder, problems)
    thermals = _images_by_stem(root, thermal_folder, problems)
    if not visuals and not thermals:
        problems.append(
            f"class folders {_rel(root, visual_folder)}/ and {_rel(root, thermal_folder)}/ are empty"
        )
    for stem in sorted(visuals.keys() - thermals.keys()):
        problems.append(
            f"{_rel(root, visuals[stem])} has no thermal partner "
            f"{_rel(root, thermal_folder)}/{stem}.*"
        )
    for stem in sorted(thermals.keys() - visuals.keys()):
        problems.append(
            f"{_rel(root, thermals[stem])} has no visual partner "
            f"{_rel(root, visual_folder)}/{stem}.*"
        )
    class_name = visual_folder.name
    return [
        Pair(visuals[stem], thermals[stem], label, class_name)
        for stem in sorted(visuals.keys() & thermals.keys())
    ]


def _inspect_files(root: Path, pairs: list[Pair], decode: bool, report: ScanReport) -> None:
    jobs: list[tuple[Path, str]] = [(p.visual, "visual") for p in pairs]
    jobs += [(p.thermal, "thermal") for p in pairs]

    def check(job: tuple[Path, str]) -> tuple[Path, ImageInfo | None, str | None]:
        path, stream = job
        try:
            info = inspect_image(path, stream)
            if decode:
                reader: Callable = (
                    image_io.read_visual if stream == "visual" else image_io.read_thermal
                )
                reader(path)
        except (ValueError, OSError) as error:
            message = str(error).replace(str(path), _rel(root, path))
            return path, None, message
        return path, info, None

    workers = min(8, os.cpu_count() or 1)
    with ThreadPoolExecutor(max_workers=workers) as pool:
        results: Iterable = pool.map(check, jobs)
        for path, info, message in results:
            if message is not None:
                report.problems.append(message)
            else:
                report.infos[path] = info


def _rel(root: Path, path: Path) -> str:
    try:
        return Path(path).relative_to(root).as_posix()
    except ValueError:
        return str(path)
