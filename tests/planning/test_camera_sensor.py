"""Camera sensor model of eq. (18): sampler vs likelihood, footprint outside the turn."""

import math

import numpy as np
import pytest

from camera.geometry import CameraModel, Pose
from companion.planning.platform import CoordinatedTurn, PlatformState, bank_angle
from companion.tracking.camera_sensor import CameraSensor

CAM = CameraModel(640, 480, hfov_rad=math.radians(24.0))
LEVEL = Pose(np.array([0.0, 0.0, -150.0]), 0.0, 0.0, 0.0)


def _binom_ok(count: int, n: int, p: float) -> bool:
    sd = math.sqrt(n * p * (1 - p))
    return abs(count - n * p) <= 4.5 * sd + 1e-9


@pytest.mark.parametrize("measurement, dim, seed", [("bearing2", 2, 1), ("azimuth", 1, 11)])
@pytest.mark.parametrize("pfa", [0.0, 0.2])
def test_sampler_empty_frequency_matches_likelihood(pfa, measurement, dim, seed):
    """Both measurements: the sampler's empty observations come as often as eq. (18) says,
    inside the footprint and out, and a detection has ``dim`` angles."""
    sensor = CameraSensor(CAM, p_miss=0.1, false_alarm_prob=pfa, measurement=measurement).at(LEVEL)
    rng = np.random.default_rng(seed)
    inside_pt = np.array([[5.0, -3.0]])
    outside_pt = np.array([[200.0, 0.0]])
    assert sensor.predict(inside_pt).inside[0] and not sensor.predict(outside_pt).inside[0]
    n = 4000
    for pts in (inside_pt, outside_pt):
        z = [sensor.sample(pts, np.ones(1), rng) for _ in range(n)]
        assert all(v.shape == (dim,) for v in z if v is not None)
        empties = sum(v is None for v in z)
        p_empty = math.exp(sensor.log_likelihood(None, pts)[0])
        assert _binom_ok(empties, n, p_empty)
    # eq. (18) values
    assert math.exp(sensor.log_likelihood(None, inside_pt)[0]) == pytest.approx(0.1 * (1 - pfa))
    assert math.exp(sensor.log_likelihood(None, outside_pt)[0]) == pytest.approx(1 - pfa)


def test_detected_bearing_is_gaussian_about_prediction():
    sensor = CameraSensor(CAM, p_miss=0.1, sigma_rad=math.radians(2.5)).at(LEVEL)
    rng = np.random.default_rng(2)
    pt = np.array([[10.0, 8.0]])
    zs = np.array(
        [z for z in (sensor.sample(pt, np.ones(1), rng) for _ in range(3000)) if z is not None]
    )
    b = sensor.predict(pt).bearing[0]
    assert np.allclose(zs.mean(axis=0), b, atol=4 * math.radians(2.5) / math.sqrt(len(zs)))
    assert np.std(zs, axis=0) == pytest.approx([math.radians(2.5)] * 2, rel=0.1)
    # likelihood integrates: density is (1 - P_miss) N(z; b, sigma^2) inside, 0 outside
    ll = sensor.log_likelihood(b, np.vstack([pt, [[300.0, 0.0]]]))
    assert math.exp(ll[0]) == pytest.approx(0.9 / (2 * math.pi * math.radians(2.5) ** 2))
    assert ll[1] == -np.inf


def test_sampler_mixture_picks_particles_by_weight():
    sensor = CameraSensor(CAM, p_miss=0.0).at(LEVEL)
    rng = np.random.default_rng(3)
    pts = np.array([[0.0, 0.0], [300.0, 0.0]])  # inside, outside
    n = 3000
    det = sum(sensor.sample(pts, np.array([0.25, 0.75]), rng) is not None for _ in range(n))
    assert _binom_ok(det, n, 0.25)


def test_attitude_uncertainty_inflates_sigma_and_false_alarm_density():
    s = CameraSensor(CAM, sigma_rad=0.03, attitude_sigma_rad=0.04)
    assert s.sigma == pytest.approx(0.05)
    posed = CameraSensor(CAM, p_miss=0.1, false_alarm_prob=0.1).at(LEVEL)
    far = np.array([[400.0, 0.0]])
    ll = posed.log_likelihood(np.array([0.0, 0.0]), far)[0]
    area = np.prod(posed.sensor.bearing_hi - posed.sensor.bearing_lo)
    assert math.exp(ll) == pytest.approx(0.1 / area)


def test_batched_likelihood_matches_single():
    posed = CameraSensor(CAM, p_miss=0.1, false_alarm_prob=0.05).at(
        Pose(np.array([3.0, 4.0, -150.0]), 0.2, 0.0, 0.7)
    )
    rng = np.random.default_rng(4)
    pts = rng.uniform(-60, 60, (200, 2))
    zs = np.array([[np.nan, np.nan], [0.01, -0.02], [0.1, 0.1]])
    many = posed.log_likelihood_many(posed.predict(pts), zs)
    for b, z in enumerate(zs):
        single = posed.log_likelihood(None if np.isnan(z[0]) else z, pts)
        assert np.array_equal(many[b], single)


@pytest.mark.parametrize("measurement", ["bearing2", "azimuth"])
@pytest.mark.parametrize(
    "kw", [{}, {"false_alarm_prob": 0.05}, {"detection_range_m": (100.0, 250.0), "p_miss": 0.0}]
)
@pytest.mark.parametrize(
    "pose",
    [
        Pose(np.array([3.0, 4.0, -150.0]), 0.3, -0.2, 0.7),
        Pose(np.array([0.0, 0.0, -80.0]), 0.9, 0.4, -2.0),  # steep bank: some points behind
        Pose(np.array([0.0, 0.0, 1.0]), 0.0, 0.0, 0.0),  # below the ground: sees nothing
    ],
)
def test_fast_prediction_and_empty_likelihood_equal_their_references(measurement, kw, pose):
    """``predict`` (one camera transform) against ``in_footprint`` + ``predicted_bearing``, and
    the empty observation (footprint only, no bearings) against the batched likelihood's empty
    row: the same bits, inside, outside and behind the camera."""
    posed = CameraSensor(CAM, measurement=measurement, **kw).at(pose)
    pts = np.random.default_rng(5).uniform(-400, 400, (500, 2))
    pred = posed.predict(pts)
    assert np.array_equal(pred.inside, CAM.in_footprint(pose, pts))
    if measurement == "bearing2":
        assert np.array_equal(pred.bearing, CAM.predicted_bearing(pose, pts)[0])
    empty_row = np.full((1, posed.sensor.obs_dim), np.nan)
    reference = posed.log_likelihood_many(pred, empty_row)[0]
    assert np.array_equal(posed.log_likelihood(None, pts), reference)
    assert pose.altitude_m <= 0.0 or 0 < pred.inside.sum() < len(pts)


@pytest.mark.parametrize("u", [0.2, -0.2])
def test_footprint_lies_on_outside_of_turn(u):
    model = CoordinatedTurn(0.2)
    state = PlatformState(0.0, 0.0, 0.4, 20.0, 150.0)
    roll = float(bank_angle(20.0, u))
    pose = Pose(np.array([0.0, 0.0, -150.0]), roll, 0.0, state.yaw)
    poly = CAM.footprint(pose).polygon
    centroid = poly.mean(axis=0)
    # turn centre: to the right of the heading for u > 0, to the left for u < 0
    right = np.array([-np.sin(state.yaw), np.cos(state.yaw)])
    centre = np.sign(u) * (20.0 / abs(u)) * right
    assert np.linalg.norm(centroid - centre) > 20.0 / abs(u) + 0.5 * 150 * math.tan(abs(roll))
    lateral = float(centroid @ right)
    assert np.sign(lateral) == -np.sign(u)  # outside: opposite side to the turn centre
    # the optical axis meets the ground h tan(phi) outside the track
    centre_px = np.array([[(CAM.width - 1) / 2, (CAM.height - 1) / 2]])
    ground, ok = CAM.back_project(pose, centre_px)
    assert ok[0]
    assert float(ground[0] @ right) == pytest.approx(-np.sign(u) * 150 * math.tan(abs(roll)))
    # and the predicted path curves toward the centre
    r = model.rollout(state, np.full((1, 5), u), 1.0)
    assert np.sign(np.array([r.north[0, -1], r.east[0, -1]]) @ right) == np.sign(u)


def test_detection_range_lowers_detection_with_slant_range_in_sampler_and_likelihood():
    """(1 - P_miss) up to r_full, linear to 0 at r_zero: the sampler's empty frequency and the
    likelihood of the empty observation agree at each range, and a detection is impossible past
    r_zero even inside the footprint."""
    wide = CameraModel(640, 480, hfov_rad=math.radians(140.0))
    sensor = CameraSensor(wide, p_miss=0.1, detection_range_m=(170.0, 320.0)).at(LEVEL)
    rng = np.random.default_rng(3)
    for east, want_detect in ((0.0, 0.9), (150.0, None), (300.0, 0.0)):
        pt = np.array([[0.0, east]])
        slant = math.hypot(150.0, east)
        expect = 0.9 * float(np.clip((320.0 - slant) / 150.0, 0.0, 1.0))
        if want_detect is not None:
            assert expect == pytest.approx(want_detect)
        assert sensor.predict(pt).inside[0]
        ll_empty = sensor.log_likelihood(None, pt)[0]
        assert math.exp(ll_empty) == pytest.approx(1.0 - expect)
        n = 3000
        detections = sum(sensor.sample(pt, np.ones(1), rng) is not None for _ in range(n))
        assert _binom_ok(detections, n, expect)
    far = np.array([[0.0, 300.0]])
    z = sensor.predict(far).bearing[0]
    assert sensor.log_likelihood(z, far)[0] == -math.inf


def test_detection_range_is_validated():
    with pytest.raises(ValueError, match="detection_range_m"):
        CameraSensor(CAM, detection_range_m=(300.0, 200.0))
    with pytest.raises(ValueError, match="detection_tail"):
        CameraSensor(CAM, detection_range_m=(100.0, 200.0), detection_tail=(0.05, 150.0))
    with pytest.raises(ValueError, match="detection_tail"):
        CameraSensor(CAM, detection_tail=(0.05, 300.0))


def test_detection_tail_catches_the_odd_far_target_and_moves_the_estimate():
    """Beyond r_zero and out to r_tail P_detect is (1 - P_miss) p_tail, in the sampler and in
    the likelihood alike; past r_tail (slant 371 m) it is 0. A far detection is then the
    target's, not clutter's: its likelihood peaks at the particle it points to."""
    wide = CameraModel(640, 480, hfov_rad=math.radians(140.0))
    kw = {"p_miss": 0.1, "detection_range_m": (170.0, 220.0)}
    tailed = CameraSensor(wide, detection_tail=(0.05, 320.0), **kw).at(LEVEL)
    rng = np.random.default_rng(4)
    for east, expect in ((0.0, 0.9), (200.0, 0.9 * 0.05), (280.0, 0.9 * 0.05), (340.0, 0.0)):
        pt = np.array([[0.0, east]])
        assert tailed.predict(pt).inside[0]
        assert math.exp(tailed.log_likelihood(None, pt)[0]) == pytest.approx(1.0 - expect)
        n = 4000
        hits = sum(tailed.sample(pt, np.ones(1), rng) is not None for _ in range(n))
        assert _binom_ok(hits, n, expect)
    kw |= {"false_alarm_prob": 0.02, "sigma_rad": math.radians(0.5)}  # a calibrated bearing
    tailed = CameraSensor(wide, detection_tail=(0.05, 320.0), **kw).at(LEVEL)
    plain = CameraSensor(wide, **kw).at(LEVEL)
    cloud = np.array([[0.0, 230.0], [0.0, 260.0], [30.0, 250.0]])
    z = tailed.predict(cloud[1:2]).bearing[0]
    ll_tail = tailed.log_likelihood(z, cloud)
    ll_plain = plain.log_likelihood(z, cloud)
    assert np.argmax(ll_tail) == 1 and ll_tail[1] - ll_tail[0] > 5.0
    assert np.ptp(ll_plain) == 0.0  # without the tail the far detection is only clutter


# -- the azimuth-only (bearing-only) measurement: one ground-plane angle ------------------------

SIGMA = math.radians(2.5)


def _azimuth_sensor(pose=LEVEL, **kw):
    return CameraSensor(CAM, measurement="azimuth", **kw).at(pose)


def test_azimuth_is_the_ground_plane_angle_with_gaussian_noise():
    # banked and yawed: the azimuth is the ground-plane angle from the aircraft, attitude-free
    pose = Pose(np.array([10.0, -4.0, -150.0]), 0.15, 0.0, 0.6)
    sensor = _azimuth_sensor(pose, p_miss=0.1)
    pts = np.array([[10.0 + 8.0, -4.0 + 8.0], [10.0, -4.0 + 12.0], [10.0 - 10.0, -4.0]])
    pred = sensor.predict(pts)
    assert pred.bearing.shape == (3, 1)
    assert pred.bearing[:, 0] == pytest.approx([math.pi / 4, math.pi / 2, math.pi])
    rng = np.random.default_rng(12)
    pt = pts[:1]
    assert sensor.predict(pt).inside[0]
    zs = np.array([z for z in (sensor.sample(pt, np.ones(1), rng) for _ in range(3000)) if z])
    assert _binom_ok(len(zs), 3000, 0.9)
    assert zs.mean() == pytest.approx(math.pi / 4, abs=4 * SIGMA / math.sqrt(len(zs)))
    assert zs.std() == pytest.approx(SIGMA, rel=0.1)
    # density (1 - P_miss) N(z; azimuth, sigma^2) of ONE angle inside, 0 outside
    far = np.array([[300.0, 0.0]])
    ll = sensor.log_likelihood(np.array([math.pi / 4]), np.vstack([pt, far]))
    assert math.exp(ll[0]) == pytest.approx(0.9 / (math.sqrt(2 * math.pi) * SIGMA))
    assert ll[1] == -np.inf
    z_off = np.array([math.pi / 4 + 2 * SIGMA])
    assert sensor.log_likelihood(z_off, pt)[0] - ll[0] == pytest.approx(-2.0)


def test_azimuth_wraps_around_plus_minus_pi():
    """A target due south of the aircraft: its azimuth is +-pi, draws fall on both sides of the
    cut and stay in (-pi, pi]; the likelihood uses the wrapped difference (no 2 pi jump)."""
    sensor = _azimuth_sensor(p_miss=0.0)
    pt = np.array([[-10.0, 0.0]])  # due south, inside the footprint of the level camera
    assert sensor.predict(pt).inside[0]
    assert abs(sensor.predict(pt).bearing[0, 0]) == pytest.approx(math.pi)
    rng = np.random.default_rng(13)
    zs = np.array([sensor.sample(pt, np.ones(1), rng)[0] for _ in range(4000)])
    assert np.all((zs > -math.pi) & (zs <= math.pi))
    assert 0.4 < np.mean(zs > 0) < 0.6  # both sides of the cut
    resid = np.mod(zs, 2 * math.pi) - math.pi  # the draws' offsets from pi
    assert np.std(resid) == pytest.approx(SIGMA, rel=0.1)  # not ~pi: wrapped, not jumped
    eps = 0.01
    a = sensor.log_likelihood(np.array([math.pi - eps]), pt)[0]
    b = sensor.log_likelihood(np.array([-math.pi + eps]), pt)[0]
    peak = sensor.log_likelihood(np.array([math.pi]), pt)[0]
    assert a == pytest.approx(b) and a - peak == pytest.approx(-0.5 * (eps / SIGMA) ** 2)
    assert np.isfinite(a) and a > math.log(0.1)
    # a particle just west of south and one just east: z = +pi - eps is near the first only
    pair = np.array([[-100.0, -0.5], [-100.0, 0.5]])  # azimuths ~ -pi + 0.005, ~pi - 0.005
    wide = CameraSensor(
        CameraModel(640, 480, hfov_rad=math.radians(120.0)), measurement="azimuth"
    ).at(LEVEL)
    ll = wide.log_likelihood(np.array([-math.pi + 0.005]), pair)
    assert ll[0] > ll[1] > ll[0] - 0.5  # 0.01 rad apart across the cut: nearly equal, finite


def test_azimuth_batched_likelihood_and_sampler_shapes():
    posed = _azimuth_sensor(
        Pose(np.array([3.0, 4.0, -150.0]), 0.2, 0.0, 0.7), p_miss=0.1, false_alarm_prob=0.05
    )
    rng = np.random.default_rng(14)
    pts = rng.uniform(-60, 60, (200, 2))
    zs = np.array([[np.nan], [0.3], [-3.1]])
    many = posed.log_likelihood_many(posed.predict(pts), zs)
    assert many.shape == (3, 200)
    for b, z in enumerate(zs):
        single = posed.log_likelihood(None if np.isnan(z[0]) else z, pts)
        assert np.array_equal(many[b], single)
    w = np.full((6, 200), 1 / 200)
    z = posed.sample_many(posed.predict(pts), w, rng.random((6, 5)), rng.standard_normal((6, 1)))
    assert z.shape == (6, 1)
    # uniform clutter over the circle: density 1 / 2 pi
    far = np.array([[400.0, 0.0]])
    clutter = _azimuth_sensor(p_miss=0.1, false_alarm_prob=0.1)
    assert math.exp(clutter.log_likelihood(np.array([2.0]), far)[0]) == pytest.approx(
        0.1 / (2 * math.pi)
    )
    zc = clutter.sample_many(
        clutter.predict(far),
        np.ones((20000, 1)),
        np.random.default_rng(15).random((20000, 5)),
        np.zeros((20000, 1)),
    )[:, 0]
    seen = zc[~np.isnan(zc)]
    assert _binom_ok(len(seen), 20000, 0.1)
    hist = np.histogram(seen, bins=4, range=(-math.pi, math.pi))[0]
    assert all(_binom_ok(int(h), len(seen), 0.25) for h in hist)


def test_measurement_is_validated_and_default_is_two_angles():
    with pytest.raises(ValueError, match="measurement"):
        CameraSensor(CAM, measurement="range")
    assert CameraSensor(CAM).obs_dim == 2 and CameraSensor(CAM, measurement="azimuth").obs_dim == 1
    assert CameraSensor(CAM).at(LEVEL).predict(np.array([[5.0, 5.0]])).bearing.shape == (1, 2)


def test_one_azimuth_fixes_a_line_two_triangulate():
    """Bearing-only: one look leaves the position spread along the line of sight; a second look
    from a position 90 deg around the target fixes it (the two-angle sensor fixes it at once)."""
    from companion.tracking.filter import ParticleFilter
    from companion.tracking.motion import RandomWalk

    wide = CameraModel(640, 480, hfov_rad=math.radians(120.0))  # both looks see the whole box
    truth = np.array([[0.0, 0.0]])
    rng = np.random.default_rng(16)
    pts = rng.uniform(-40.0, 40.0, (20000, 2))
    pose_a = Pose(np.array([-100.0, 0.0, -150.0]), 0.0, 0.0, 0.0)  # south of it: LOS north
    pose_b = Pose(np.array([0.0, -100.0, -150.0]), 0.0, 0.0, math.pi / 2)  # west: LOS east

    def spread(measurement, poses):
        pf = ParticleFilter.from_prior(RandomWalk(var_per_s=1e-6), pts, np.random.default_rng(0))
        sensor = CameraSensor(wide, p_miss=0.0, measurement=measurement)
        for pose in poses:
            posed = sensor.at(pose)
            assert posed.predict(truth).inside[0]
            z = posed.predict(truth).bearing[0]  # noise-free look
            pf.update(posed, z)
        return np.sqrt(np.diag(pf.estimate()[1]))  # sd (north, east)

    # the wedge of one azimuth at 60-140 m is 2.6-6.1 m (1 sigma) wide
    sd_one = spread("azimuth", [pose_a])
    assert sd_one[0] > 15.0 and sd_one[1] < 7.0  # a line along the LOS (north)
    sd_two = spread("azimuth", [pose_a, pose_b])
    assert np.all(sd_two < 7.0) and sd_two[0] < sd_one[0] / 3.0
    sd_bearing2 = spread("bearing2", [pose_a])
    # two angles: a blob after one look (along the LOS slant 180 m x sigma / sin(56 deg) = 9.5 m)
    assert np.all(sd_bearing2 < 12.0)
