"""The house's floors: imports only run downwards.

preprocessing (ground floor) <- calibration, plants18, deepfusenet.runtime (TensorFlow-free)
<- deepfusenet's Keras sub-packages <- train.py / export.py. Two checks: a static walk over every
module's import statements, and a fresh interpreter that imports the TensorFlow-free floors and
looks at sys.modules.
"""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]

# package (or sub-package) -> the top-level packages of ours it must never import
FORBIDDEN = {
    "preprocessing": ("deepfusenet", "calibration", "plants18"),
    "calibration": ("deepfusenet", "plants18"),
    "plants18": ("deepfusenet", "calibration"),
    "deepfusenet/runtime": ("tensorflow", "keras", "tf2onnx"),
}


def imported_modules(path: Path) -> list[tuple[int, str]]:
    """(line, dotted module name) of every import statement in ``path``, nested ones included."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def upward_imports(folder: str, forbidden: tuple[str, ...]) -> list[str]:
    arrows = []
    for path in sorted((REPO / folder).rglob("*.py")):
        for line, module in imported_modules(path):
            if module.split(".")[0] in forbidden:
                arrows.append(f"{path.relative_to(REPO)}:{line} imports {module}")
    return arrows


@pytest.mark.parametrize("folder", sorted(FORBIDDEN))
def test_no_import_runs_up_a_floor(folder):
    assert upward_imports(folder, FORBIDDEN[folder]) == []


def test_the_walk_sees_an_upward_import(tmp_path):
    # the check itself can fail: a module with a nested upward import is caught
    (tmp_path / "mod.py").write_text("def f():\n    from deepfusenet.models import backbone\n")
    assert imported_modules(tmp_path / "mod.py") == [(2, "deepfusenet.models")]


_PROBE = """
import importlib, json, pkgutil, sys
import calibration, preprocessing, plants18, deepfusenet.runtime
imported = []
for package in (preprocessing, calibration, plants18, deepfusenet.runtime):
    for info in pkgutil.walk_packages(package.__path__, package.__name__ + "."):
        if info.name.endswith("__main__"):
            continue
        importlib.import_module(info.name)
        imported.append(info.name)
heavy = sorted(name for name in sys.modules
               if name.split(".")[0] in ("tensorflow", "keras", "tf2onnx") or name == "matplotlib.pyplot")
print(json.dumps({"imported": imported, "heavy": heavy}))
"""


def test_tensorflow_free_floors_leave_tensorflow_keras_and_pyplot_unimported():
    done = subprocess.run(
        [sys.executable, "-c", _PROBE], cwd=REPO, capture_output=True, text=True, timeout=120
    )
    assert done.returncode == 0, done.stderr
    found = json.loads(done.stdout.strip().splitlines()[-1])
    assert "preprocessing.trf" in found["imported"] and "preprocessing.thermal" in found["imported"]
    assert "deepfusenet.runtime.vegetation_runtime" in found["imported"], found
    assert any(name.startswith("calibration.") for name in found["imported"]), found
    assert found["heavy"] == [], f"imported by {found['imported']}: {found['heavy']}"
