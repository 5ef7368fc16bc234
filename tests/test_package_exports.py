"""Every sub-package's __all__ names resolve, to objects defined in the module it names."""

import importlib

import pytest

PACKAGES = [
    f"deepfusenet.{name}" for name in ("models", "data", "training", "export", "runtime", "scenes")
]
PACKAGES += ["calibration", "preprocessing"]


@pytest.mark.parametrize("package", PACKAGES)
def test_every_public_name_resolves(package):
    module = importlib.import_module(package)
    assert module.__all__, package
    for name in module.__all__:
        value = getattr(module, name)
        assert getattr(value, "__name__", name) == name


def test_an_unknown_name_is_an_attribute_error():
    runtime = importlib.import_module("deepfusenet.runtime")
    with pytest.raises(AttributeError, match="no attribute 'nothing_here'"):
        runtime.nothing_here  # noqa: B018
