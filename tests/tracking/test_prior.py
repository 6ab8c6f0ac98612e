"""The initial cloud: uniform over the box, or over its road corridor for a road vehicle."""

import numpy as np
import pytest

from companion.tracking.prior import uniform_prior
from infotrack.roads import Road, RoadNetwork

ROADS = RoadNetwork([Road(np.array([[-500.0, 20.0], [500.0, 20.0]]), False, "both", 6.0)], 10.0)


def test_box_prior_fills_the_box_uniformly():
    p = uniform_prior([0.0, 100.0], [150.0, 50.0], 20000, np.random.default_rng(1))
    assert p.shape == (20000, 2)
    assert np.all(np.abs(p - [0.0, 100.0]) <= [150.0, 50.0])
    # a quarter of the box holds a quarter of the points
    share = np.mean((p[:, 0] < 0.0) & (p[:, 1] < 100.0))
    assert share == pytest.approx(0.25, abs=0.01)


def test_road_prior_keeps_only_the_road_corridor_of_the_box():
    rng = np.random.default_rng(2)
    p = uniform_prior([0.0, 0.0], [150.0, 150.0], 5000, rng, ROADS)
    assert p.shape == (5000, 2)
    assert np.all(ROADS.nearest(p)[0] <= 10.0)
    assert np.all(np.abs(p) <= 150.0)
    # uniform along the road inside the box, not piled at one place
    assert np.std(p[:, 0]) == pytest.approx(300.0 / np.sqrt(12.0), rel=0.05)


def test_road_prior_of_a_box_away_from_every_road_is_an_error():
    with pytest.raises(ValueError, match="too little road"):
        uniform_prior([0.0, 2000.0], [100.0, 100.0], 10, np.random.default_rng(3), ROADS)


def test_live_filter_with_too_thin_a_road_corridor_is_a_user_error(monkeypatch):
    import companion.tracking.prior as prior_mod
    from companion.pipeline.builders import build_filter, build_motion
    from companion.pipeline.config import companion_config
    from infotrack.config import UserError

    cfg = companion_config(
        {
            "prior": {"on_roads": True, "centre_ne_m": [0.0, 0.0], "size_m": [1000.0, 1000.0]},
            "world": {"roads": [{"points_m": [[0, 0], [0, 50]]}]},
        }
    )
    monkeypatch.setattr(prior_mod, "MAX_DRAWS", 1)  # the corridor holds ~1 in 1000 of the box
    with pytest.raises(
        UserError, match=r"key 'prior\.on_roads': the prior box holds too little road"
    ):
        build_filter(cfg, build_motion(cfg), np.random.default_rng(0))
