"""On the sample plants18 scenes TRF makes fewer false detections than MNDVI, as in the thesis
(MNDVI TPR 86.74 % / FP 32.5; TRF 75.16 % / 11.75), from the generator's physics, by day and by
night (where people, far warmer than the vegetation, are in the frame)."""

from __future__ import annotations

import pytest

from plants18.generate import generate_sample
from preprocessing.metrics import pooled_metrics
from preprocessing.scene_io import load_scene, pair_scene_folders
from preprocessing.trf import mndvi_mask, trf_mask


@pytest.fixture(scope="module")
def scenes_by_time(tmp_path_factory):
    """{"day": [...], "night": [...]}: the same 4 scene layouts rendered by day and by night."""
    root = generate_sample(
        tmp_path_factory.mktemp("plants18") / "sample",
        train=1, val=1, test=1, n_scenes=4, n_donuts=1, time_of_day="both", seed=0,
    )  # fmt: skip
    folder = root / "scenes"
    scenes = pair_scene_folders(folder / "visual", folder / "ir", folder / "masks")
    loaded = [load_scene(scene) for scene in scenes]
    by_time = {
        when: [s for s in loaded if s.name.endswith(f"_{when}")] for when in ("day", "night")
    }
    assert all(len(found) == 4 for found in by_time.values()), [s.name for s in loaded]
    return by_time


@pytest.mark.slow
@pytest.mark.parametrize(
    ("scene_time", "time_of_day"),
    [("day", "day"), ("day", "auto"), ("night", "night"), ("night", "auto")],
)
def test_trf_has_fewer_false_detections_than_mndvi(scenes_by_time, scene_time, time_of_day):
    scenes = scenes_by_time[scene_time]
    truths = [scene.mask for scene in scenes]
    mndvi = pooled_metrics([mndvi_mask(s.visual, s.ir) for s in scenes], truths)
    trf = pooled_metrics(
        [trf_mask(s.visual, s.ir, time_of_day=time_of_day) for s in scenes], truths
    )
    assert trf["fpr"] < mndvi["fpr"], (trf, mndvi)
    assert trf["fp_tp"] < mndvi["fp_tp"], (trf, mndvi)
    assert trf["tpr"] > 0.5, trf  # it still finds vegetation
