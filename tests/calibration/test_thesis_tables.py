"""The arithmetic of the thesis's Tables 17-19 redone from its own numbers (eq. 12-13).

Every figure below is copied from ``../shared/thesis/dissertation.txt`` (Table 17 ~4620-4650,
Table 18 ~4730-4770, Table 19 ~4840-4850, the text around them). The tests state which cells
the formulas reproduce and which they cannot; docs/thesis.md quotes the verdicts.
"""

from __future__ import annotations

import math

import pytest

from calibration.fitness import fitness_f, rca_score

SETS = ("sparse", "moderate", "dense")
#: Table 18, RCA (None: "Failed").
RCA = {
    "DSC": (1.1278, 0.9783, 0.97086),
    "BL1": (2.0285, 0.98198, 0.9855),
    "BL2": (1.1142, 0.976033, 0.9762),
    "BL3": (2.7058, 1.05831, None),
}
#: Table 18, |RCA-1| ("1,0285" read as 1.0285).
RCA_SCORE = {
    "DSC": (0.089742, 0.05147, 0.0541),
    "BL1": (1.0285, 0.047553, 0.0532),
    "BL2": (0.1465, 0.05083, 0.0535),
    "BL3": (1.7058, 0.19132, None),
}
#: Table 19, f(RCA, eps, t) ("1,969" read as 1.969).
F = {
    "DSC": (0.11796, 0.0499, 0.05326),
    "BL1": (4.0827, 2.6580, 21.4600),
    "BL2": (1.969, 6.4555, 52.7600),
    "BL3": (18.130, 94.70, None),
}
#: Table 17 (one column per method; the table does not say which set).
TABLE17 = {
    "DSC": {"error": 0.00265, "std": 0.013, "uncertainty": 0.00192, "time": 0.017},
    "BL1": {"error": 2.0057, "std": 0.6928, "uncertainty": 0.1011, "time": 2.09},
    "BL2": {"error": 0.94, "std": 0.3557, "uncertainty": 0.05819, "time": 53.43},
    "BL3": {"error": 16.5660, "std": 13.9032, "uncertainty": 0.4707, "time": 325.2127},
}
#: DSC per set, from the text after Table 18 (error ~4776, time ~4794).
DSC_ERROR = (1.526e-5, 0.0628, 0.00265)
DSC_TIME = (0.032, 0.084, 0.17)


def _cells(table):
    return {
        (m, s): v
        for m, row in table.items()
        for s, v in zip(SETS, row, strict=True)
        if v is not None
    }


def test_table18_score_is_abs_rca_minus_1_only_where_rca_is_far_from_1():
    exact = {
        cell
        for cell, r in _cells(RCA).items()
        if rca_score(r) == pytest.approx(RCA_SCORE[cell[0]][SETS.index(cell[1])], abs=5e-5)
    }
    assert exact == {("BL1", "sparse"), ("BL3", "sparse")}


def test_table18_score_is_a_mean_of_per_board_deviations_except_dsc_sparse():
    # the mean over boards of |RCA_i - 1| is >= |mean RCA_i - 1| (triangle inequality); a cell
    # below |RCA - 1| cannot come from the boards whose mean RCA the table prints
    impossible = {
        cell
        for cell, r in _cells(RCA).items()
        if RCA_SCORE[cell[0]][SETS.index(cell[1])] < rca_score(r) - 5e-5
    }
    assert impossible == {("DSC", "sparse")}  # 0.089742 < |1.1278 - 1| = 0.1278


def test_table19_f_is_not_eq12_of_the_dsc_figures():
    # eq. 12 from the DSC's own |RCA - 1| (Table 18), error and time (text): none matches
    for k, s in enumerate(SETS):
        f = fitness_f(RCA_SCORE["DSC"][k], DSC_ERROR[k], DSC_TIME[k])
        assert abs(f - F["DSC"][k]) > 0.02, s
    assert fitness_f(RCA_SCORE["DSC"][0], DSC_ERROR[0], DSC_TIME[0]) == pytest.approx(
        0.0953, abs=1e-4
    )


def test_table19_cells_that_no_eps_or_t_can_give():
    # f = sqrt(a^2 + b^2 + c^2) >= each term: f below |RCA - 1| is impossible for any eps and t,
    # and f below Table 17's time is impossible with that time
    below_score = {
        cell for cell, f in _cells(F).items() if f < RCA_SCORE[cell[0]][SETS.index(cell[1])]
    }
    assert below_score == {("DSC", "moderate"), ("DSC", "dense")}
    below_time = {cell for cell, f in _cells(F).items() if f < TABLE17[cell[0]]["time"]}
    assert below_time == {
        ("BL2", "sparse"),
        ("BL2", "moderate"),
        ("BL2", "dense"),
        ("BL3", "sparse"),
        ("BL3", "moderate"),
    }


def test_table19_bl1_is_not_eq12_of_table17():
    for k, s in enumerate(SETS):
        f = fitness_f(RCA_SCORE["BL1"][k], TABLE17["BL1"]["error"], TABLE17["BL1"]["time"])
        assert abs(f - F["BL1"][k]) > 0.2, s


def test_table17_uncertainty_is_std_over_sqrt_47_for_dsc_and_bl1_only():
    # the standard error of a mean over the 47 boards of the dense set, to the printed digits
    n = {m: (row["std"] / row["uncertainty"]) ** 2 for m, row in TABLE17.items()}
    assert TABLE17["BL1"]["std"] / math.sqrt(47) == pytest.approx(0.1011, abs=5e-5)
    # DSC's std is printed to 2 digits: 0.0125 .. 0.0135 over sqrt(47) brackets 0.00192
    assert 0.0125 / math.sqrt(47) < 0.00192 < 0.0135 / math.sqrt(47)
    assert n["BL2"] == pytest.approx(37.4, abs=0.1)  # no board count of any set
    assert n["BL3"] == pytest.approx(872.5, abs=1.0)


def test_table17_centre_and_focal_statements():
    # "the center is off by 68.8 pixels in the y direction" (BL3 309.8056 vs the actual ~241)
    assert 309.8056 - 241 == pytest.approx(68.8, abs=0.01)
    # "a 5% delta in focal length": DSC 264.99 vs BL2 251.01
    assert 264.99 / 251.01 - 1 == pytest.approx(0.056, abs=0.001)
    # Table 17's DSC error is the text's dense figure; its time is a tenth of the dense time
    assert TABLE17["DSC"]["error"] == DSC_ERROR[2]
    assert TABLE17["DSC"]["time"] == pytest.approx(DSC_TIME[2] / 10)
