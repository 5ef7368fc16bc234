"""TRF and the MNDVI mask: synthetic known answers and the CWFID oracle."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from preprocessing.image_io import read_visual
from preprocessing.metrics import pooled_metrics
from preprocessing.trf import fuse_masks, index_threshold, mndvi_mask, trf_details, trf_mask


def _scene(time_of_day="day", sky=True):
    """A 64x64 scene: a leafy square (low red, cool by day), a green-painted board that looks like
    vegetation to MNDVI (low red) but is warm by day, grey pavement and (top rows) a cold sky.
    By night the leaves are warmer than the pavement, the board cooler, and a person in dark
    clothes (low red: MNDVI takes them for vegetation too) is the warmest thing in the frame."""
    visual = np.full((64, 64, 3), 140, np.uint8)  # pavement
    thermal = np.full((64, 64), 170.0, np.float32)  # sun-heated pavement
    truth = np.zeros((64, 64), bool)
    truth[8:28, 8:28] = True
    visual[truth] = (30, 120, 30)
    board = np.zeros_like(truth)
    board[40:56, 36:60] = True
    visual[board] = (25, 110, 40)
    thermal[truth] = 90.0  # transpiring leaves, cooler
    thermal[board] = 200.0  # paint in the sun, hotter
    if time_of_day == "night":
        thermal = np.where(truth, 150.0, np.where(board, 60.0, 80.0)).astype(np.float32)
        thermal[40:56, 4:16] = 230.0  # a person
        visual[40:56, 4:16] = (40, 60, 50)
        board[40:56, 4:16] = True  # one more false detection for MNDVI
    if sky:
        visual[:4] = (150, 190, 240)
        thermal[:4] = 20.0  # the sky is the coldest surface in LWIR, by day and by night
    return visual, thermal, truth, board


def test_index_threshold_separates_two_index_populations():
    index = np.concatenate([np.full(300, -0.2), np.full(100, 0.6)]).reshape(20, 20)
    threshold = index_threshold(index.astype(np.float32))
    assert -0.2 < threshold < 0.6


@pytest.mark.parametrize("time_of_day", ["day", "night"])
def test_trf_rejects_what_mndvi_takes_for_vegetation(time_of_day):
    visual, thermal, truth, board = _scene(time_of_day)
    mndvi = mndvi_mask(visual, thermal)
    assert mndvi[truth].all() and mndvi[board].all()  # MNDVI is fooled by the board
    trf = trf_mask(visual, thermal, time_of_day=time_of_day)
    np.testing.assert_array_equal(trf, truth)
    auto = trf_details(visual, thermal, time_of_day="auto")
    assert auto.time_of_day == time_of_day


@pytest.mark.parametrize("dtype", [np.uint8, np.uint16, np.float32])
def test_trf_accepts_ir_dtypes(dtype):
    visual, thermal, truth, _ = _scene()
    if dtype == np.uint16:
        ir = (thermal * 30 + 5000).astype(np.uint16)  # radiometric counts: stretched to 0-255
    else:
        ir = thermal.astype(dtype)
    np.testing.assert_array_equal(trf_mask(visual, ir), truth)


def test_two_thermal_classes_for_frames_without_sky():
    visual, thermal, truth, _ = _scene(sky=False)
    np.testing.assert_array_equal(trf_mask(visual, thermal, thermal_classes=2), truth)


def test_union_contains_mndvi_and_intersection_is_inside_it():
    visual, thermal, truth, _ = _scene()
    thermal[28:34, 8:28] = 95.0  # cool shadow below the leaves, not green
    details = trf_details(visual, thermal, fusion="union")
    assert (details.mask | ~details.mndvi_mask).all()
    assert details.mask[28:34, 8:28].all()  # thermal region connected to MNDVI seeds
    intersection = trf_mask(visual, thermal)
    assert not (intersection & ~details.mndvi_mask).any()


@pytest.mark.parametrize("time_of_day", ["day", "night"])
@pytest.mark.parametrize("colour_check", [False, True])
def test_fusing_one_result_again_gives_either_fusion(time_of_day, colour_check):
    # The CLI's trf_union fuses the intersection's TrfResult again instead of rerunning TRF.
    visual, thermal, _, _ = _scene(time_of_day)
    thermal[28:34, 8:28] = 95.0
    details = trf_details(visual, thermal, time_of_day=time_of_day, colour_check=colour_check)
    rgb = visual if colour_check else None
    for fusion in ("intersection", "union"):
        expected = trf_details(
            visual, thermal, fusion=fusion, time_of_day=time_of_day, colour_check=colour_check
        ).mask
        fused = fuse_masks(details.mndvi_mask, details.thermal_region, fusion, rgb)
        np.testing.assert_array_equal(fused, expected)
    with pytest.raises(ValueError, match="fusion must be one of"):
        fuse_masks(details.mndvi_mask, details.thermal_region, "both")


def test_genetic_split_and_colour_check_run():
    visual, thermal, truth, _ = _scene()
    genetic = trf_mask(visual, thermal, thermal_split="genetic")
    np.testing.assert_array_equal(genetic, truth)
    coloured = trf_mask(visual, thermal, colour_check=True)
    np.testing.assert_array_equal(coloured, truth)


def test_bad_inputs_are_refused():
    visual, thermal, _, _ = _scene()
    with pytest.raises(ValueError, match="register or resize the IR frame"):
        trf_mask(visual, thermal[:, :10])
    with pytest.raises(ValueError, match="fusion must be one of"):
        trf_mask(visual, thermal, fusion="sum")
    with pytest.raises(ValueError, match="time_of_day must be one of"):
        trf_mask(visual, thermal, time_of_day="noon")
    with pytest.raises(ValueError, match="thermal_classes must be 2 or 3"):
        trf_mask(visual, thermal, thermal_classes=4)
    with pytest.raises(TypeError, match="must be uint8"):
        mndvi_mask(visual.astype(np.float32), thermal)


@pytest.mark.shared
@pytest.mark.slow
def test_cwfid_automatic_mndvi_threshold_reaches_iou_080(shared):
    """CWFID: R == B == red, G == NIR; masks 0 = vegetation. MNDVI with IR = NIR is NDVI."""
    folder = shared / "data" / "cwfid"
    preds, truths = [], []
    for number in range(1, 21):
        image = read_visual(folder / "images" / f"{number:03d}_image.png")
        mask = cv2.imread(str(folder / "masks" / f"{number:03d}_mask.png"), cv2.IMREAD_UNCHANGED)
        preds.append(mndvi_mask(image, image[:, :, 1]))
        truths.append(mask == 0)
    pooled = pooled_metrics(preds, truths)
    assert pooled["iou"] >= 0.80, pooled
