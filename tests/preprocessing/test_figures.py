"""preprocessing.figures.save_figure: atomic, format from the suffix, no pyplot state."""

import pytest
from matplotlib.figure import Figure

from preprocessing.figures import save_figure


def test_save_figure_writes_by_suffix(tmp_path):
    figure = Figure()
    figure.subplots().plot([0, 1], [1, 0])
    assert save_figure(figure, tmp_path / "sub" / "a.png", dpi=50) == tmp_path / "sub" / "a.png"
    assert (tmp_path / "sub" / "a.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    save_figure(Figure(), tmp_path / "b.svg")
    assert b"<svg" in (tmp_path / "b.svg").read_bytes()[:500]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.svg", "sub"]


def test_failed_save_keeps_the_old_file(tmp_path):
    target = tmp_path / "a.png"
    target.write_bytes(b"old")
    with pytest.raises(ValueError, match="not supported"):
        save_figure(Figure(), target, format="no-such-format")
    assert target.read_bytes() == b"old"
    assert [p.name for p in tmp_path.iterdir()] == ["a.png"]
