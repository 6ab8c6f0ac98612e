"""The planner's calibration statistics (``planning.calibration``) on hand-made plan logs."""

import numpy as np
import pytest

from companion.planning.calibration import (
    CalibrationSeries,
    calibration,
    realised_ranks,
    sample_band,
)

BASE = np.arange(5.0)  # samples 0..4: linear 5 % quantile 0.2, 95 % quantile 3.8


def hand_log():
    """Six plans of five sampled costs; the fifth was never realised."""
    sampled = np.vstack([BASE + 10.0, BASE, BASE, BASE, BASE, BASE])
    predicted = sampled.mean(axis=1)  # 12, 2, 2, 2, 2, 2
    realised = np.array([12.0, 3.8, 3.9, -1.0, np.nan, 0.2])
    return predicted, sampled, realised


def test_band_and_ranks_of_the_hand_log():
    _, sampled, realised = hand_log()
    assert sample_band(sampled[1:2]) == pytest.approx(np.array([[0.2, 3.8]]))
    ok = np.isfinite(realised)
    assert realised_ranks(sampled[ok], realised[ok]).tolist() == [2, 4, 4, 0, 1]


def test_hand_log_gives_known_coverage_bias_and_ranks():
    predicted, sampled, realised = hand_log()
    c = calibration(predicted, sampled, realised)
    assert c["n_plans"] == 5 and c["n_samples"] == 5
    # inside [q05, q95] (bounds included): 12 in [10.2, 13.8], 3.8 (the 95 % quantile), 0.2 (the
    # 5 % quantile); outside: 3.9 and -1
    assert c["coverage_90"] == pytest.approx(3 / 5)
    diffs = np.array([12 - 12, 2 - 3.8, 2 - 3.9, 2 - (-1.0), 2 - 0.2])
    assert c["bias_nat"] == pytest.approx(diffs.mean())
    assert c["mean_abs_error_nat"] == pytest.approx(np.abs(diffs).mean())
    assert c["rank_histogram"] == [1, 1, 1, 0, 2, 0]
    assert sum(c["rank_histogram"]) == c["n_plans"]
    assert c["zero_spread_share"] == 0.0


def test_identical_samples_are_a_zero_width_band():
    """All samples equal (nothing could be seen): only an exact hit is covered."""
    sampled = np.vstack([np.full(4, 7.0), np.full(4, 7.0), np.full(4, 7.0), BASE[:4]])
    realised = np.array([7.0, 7.0 + 1e-9, 7.0 - 1e-9, 1.5])
    c = calibration(sampled.mean(axis=1), sampled, realised)
    assert c["zero_spread_share"] == pytest.approx(3 / 4)
    assert c["coverage_90"] == pytest.approx(2 / 4)  # the exact hit and the spread plan
    assert c["rank_histogram"] == [2, 0, 1, 0, 1]


def test_a_known_shift_is_the_bias():
    rng = np.random.default_rng(3)
    sampled = rng.normal(20.0, 2.0, size=(40, 10))
    predicted = sampled.mean(axis=1)
    c = calibration(predicted, sampled, predicted - 0.75)
    assert c["bias_nat"] == pytest.approx(0.75)
    assert c["mean_abs_error_nat"] == pytest.approx(0.75)
    c = calibration(predicted, sampled, predicted + 1.5)
    assert c["bias_nat"] == pytest.approx(-1.5)


def test_realised_far_above_or_below_every_sample():
    sampled = np.tile(BASE, (4, 1))
    above = calibration(sampled.mean(axis=1), sampled, np.full(4, 100.0))
    assert above["coverage_90"] == 0.0
    assert above["rank_histogram"] == [0, 0, 0, 0, 0, 4]  # predictions too low: all at rank S
    below = calibration(sampled.mean(axis=1), sampled, np.full(4, -100.0))
    assert below["rank_histogram"] == [4, 0, 0, 0, 0, 0]
    assert below["bias_nat"] == pytest.approx(102.0)


def test_draws_of_the_realised_distribution_cover_ninety_percent():
    """Realised costs drawn from each plan's own predictive distribution: coverage near 0.9 and a
    flat rank histogram; a predictive spread half as wide covers far less and is U-shaped."""
    rng = np.random.default_rng(11)
    p, s = 4000, 19
    centre = rng.uniform(10.0, 40.0, p)
    sampled = centre[:, None] + rng.normal(0.0, 1.0, (p, s))
    realised = centre + rng.normal(0.0, 1.0, p)
    c = calibration(sampled.mean(axis=1), sampled, realised)
    # the linear 5-95 % band of 19 draws runs from 0.9 of the way between the two lowest to 0.1
    # of the way between the two highest; a new draw falls in each of the 20 gaps between and
    # beyond them with probability 1/20: coverage about (16 + 0.1 + 0.1) / 20 = 0.81
    assert 0.77 < c["coverage_90"] < 0.85
    hist = np.asarray(c["rank_histogram"])
    assert len(hist) == s + 1
    assert hist.max() < 1.5 * p / (s + 1) and hist.min() > 0.5 * p / (s + 1)
    narrow = centre[:, None] + rng.normal(0.0, 0.5, (p, s))
    cn = calibration(narrow.mean(axis=1), narrow, realised)
    assert cn["coverage_90"] < 0.6
    hn = np.asarray(cn["rank_histogram"])
    assert hn[0] > 3 * hn[s // 2] and hn[-1] > 3 * hn[s // 2]


def test_nothing_realised_gives_none_not_nan():
    none = calibration(np.zeros(0), np.zeros((0, 20)), np.zeros(0))
    assert none["n_plans"] == 0
    assert all(none[k] is None for k in ("bias_nat", "coverage_90", "mean_abs_error_nat"))
    assert none["rank_histogram"] is None and none["zero_spread_share"] is None
    nan = calibration([1.0, 2.0], [[1.0, 2.0], [2.0, 3.0]], [np.nan, np.nan])
    assert nan["n_plans"] == 0 and nan["bias_nat"] is None
    assert calibration([], [], [])["coverage_90"] is None


def test_shapes_must_agree():
    with pytest.raises(ValueError):
        calibration([1.0, 2.0], [[1.0, 2.0]], [1.0, 2.0])
    with pytest.raises(ValueError):
        calibration([1.0], [[1.0]], [1.0, 2.0])


def test_series_pool_and_calibrate():
    predicted, sampled, realised = hand_log()
    t = np.arange(6.0)
    a = CalibrationSeries(t[:3], predicted[:3], np.ones(3), sampled[:3], realised[:3])
    b = CalibrationSeries(t[3:], predicted[3:], np.ones(3), sampled[3:], realised[3:])
    pooled = CalibrationSeries.pooled([a, b])
    assert pooled.calibration() == calibration(predicted, sampled, realised)
    assert a.calibration()["n_plans"] == 3 and b.calibration()["n_plans"] == 2
    with pytest.raises(ValueError):
        CalibrationSeries(t, predicted, np.ones(2), sampled, realised)
