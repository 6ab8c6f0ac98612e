"""Colour classifier: detections on rendered frames at known truth, distractors rejected, zero or
several blobs, area limits, hue wrap, border rule, configuration errors."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from camera.classify import ColourClassifier
from camera.evaluate import Tally, demo_roads, random_case, score_frame
from camera.geometry import CameraModel, Pose
from camera.ground import GroundScene
from camera.render import SceneRenderer
from infotrack.config import ConfigError

TARGET_BGR = (0, 90, 255)


def test_detects_the_target_on_random_rendered_frames() -> None:
    """Random poses (100-200 m, roll +-30, pitch +-10 deg), distractors, noise, blur, exposure
    jitter: the projected truth is found and bearings are far inside the 2.5 deg sensor sigma."""
    camera = CameraModel()
    renderer = SceneRenderer(
        camera,
        GroundScene(demo_roads(), seed=11),
        noise_sigma=3.0,
        blur_sigma_px=0.6,
        exposure_jitter=0.15,
    )
    clf = ColourClassifier()
    rng = np.random.default_rng(2024)
    tally = Tally()
    for _ in range(90):
        case = random_case(rng, camera)
        img = renderer.render(case.pose, case.target_ne, case.heading, rng)
        dets = clf.detect(img, camera, case.pose.altitude_m)
        centre, corners = renderer.target_pixels(case.pose, case.target_ne, case.heading)
        score_frame(tally, camera, case, centre, corners, dets)
    assert tally.full >= 25 and tally.absent >= 15
    assert tally.recall >= 0.97
    assert tally.precision >= 0.97
    err = np.degrees(tally.bearing_errors_rad)
    assert np.percentile(err, 95) < 0.2 and np.median(err) < 0.05


def find_distractor(scene: GroundScene, kind: str) -> np.ndarray:
    for ci in range(-20, 20):
        for cj in range(-20, 20):
            for d in scene.distractors_in_cell(ci, cj):
                if d.kind == kind:
                    return d.centre_ne
    raise AssertionError(f"no {kind} distractor")


@pytest.mark.parametrize("kind", ["near_hue_low_sat", "near_hue_sat", "litter", "tarp", "car"])
def test_distractors_are_rejected_and_the_target_beside_them_is_found(kind: str) -> None:
    camera = CameraModel()
    scene = GroundScene(demo_roads(), seed=4)
    renderer = SceneRenderer(camera, scene, noise_sigma=2.0)
    clf = ColourClassifier()
    where = find_distractor(scene, kind)
    rng = np.random.default_rng(0)
    for h in (100.0, 200.0):
        pose = Pose([*where, -h], 0.0, 0.0, 0.3)
        # the distractor is in view (centre of the image) ...
        assert camera.in_footprint(pose, where[None, :]).all()
        img = renderer.render(pose, None, 0.0, rng)
        assert clf.detect(img, camera, h) == []
        # ... and the target 12 m beside it is the one detection
        target = where + np.array([0.0, 12.0])
        img = renderer.render(pose, target, 0.0, rng)
        dets = clf.detect(img, camera, h)
        truth, _ = camera.project(pose, target[None, :])
        assert len(dets) == 1
        np.testing.assert_allclose(dets[0].centroid_px, truth[0], atol=0.5)


def blank(h: int = 480, w: int = 640) -> np.ndarray:
    return np.full((h, w, 3), (60, 120, 70), np.uint8)


def box(img: np.ndarray, x: int, y: int, w: int, h: int, colour=TARGET_BGR) -> None:
    cv2.rectangle(img, (x, y), (x + w - 1, y + h - 1), colour, -1)


def test_zero_and_several_blobs() -> None:
    camera = CameraModel()
    clf = ColourClassifier()
    assert clf.detect(blank(), camera) == []
    img = blank()
    box(img, 100, 100, 40, 20)
    box(img, 400, 300, 30, 30)
    dets = sorted(clf.detect(img, camera), key=lambda d: d.centroid_px[0])
    assert len(dets) == 2
    np.testing.assert_allclose(dets[0].centroid_px, [119.5, 109.5])
    np.testing.assert_allclose(dets[1].centroid_px, [414.5, 314.5])
    assert [d.area_px for d in dets] == [800, 900]
    assert all(0.9 <= d.score <= 1.0 for d in dets)
    np.testing.assert_allclose(dets[1].bearing, camera.bearing_of_pixel(dets[1].centroid_px)[0])


def test_area_limits_follow_altitude() -> None:
    camera = CameraModel()
    clf = ColourClassifier()
    fx = camera.K[0, 0]
    for h in (100.0, 200.0):
        nominal = 4.5 * 2.0 * (fx / h) ** 2
        lo, hi = clf.area_limits(camera, h)
        assert lo == pytest.approx(0.2 * nominal) and hi == pytest.approx(2.0 * nominal)
        for area_factor, found in ((1.0, True), (0.1, False), (2.5, False)):
            img = blank()
            side = round(math.sqrt(area_factor * nominal))
            box(img, 200, 100, side, side)
            assert bool(clf.detect(img, camera, h)) == found
        # without the altitude, the fixed pixel limits apply
        img = blank()
        box(img, 200, 100, 5, 5)  # 25 px < min_area_px = 30
        assert clf.detect(img, camera) == []


def test_border_blobs_dropped_unless_asked() -> None:
    camera = CameraModel()
    img = blank()
    box(img, 0, 200, 30, 30)
    assert ColourClassifier().detect(img, camera) == []
    assert len(ColourClassifier(reject_border=False).detect(img, camera)) == 1


def test_hue_band_wraps_through_red() -> None:
    camera = CameraModel()
    img = blank()
    box(img, 300, 200, 30, 30, colour=(10, 10, 240))  # pure red, hue ~0
    assert ColourClassifier().detect(img, camera) == []
    clf = ColourClassifier.from_config({"hue_min_deg": 350.0, "hue_max_deg": 10.0})
    assert len(clf.detect(img, camera)) == 1


def test_bad_image_is_an_error() -> None:
    with pytest.raises(ValueError, match="image"):
        ColourClassifier().detect(np.zeros((10, 10), np.uint8), CameraModel())


@pytest.mark.parametrize(
    "table, match",
    [
        ({"saturation_min": 1.5}, "classifier.saturation_min"),
        ({"min_area_px": 100, "max_area_px": 10}, "classifier.min_area_px"),
        ({"min_area_fraction": 3.0}, "classifier.min_area_fraction"),
        ({"hue": 3}, "unknown key 'classifier.hue'"),
    ],
)
def test_classifier_config_errors_name_the_key(table, match) -> None:
    with pytest.raises(ConfigError, match=match):
        ColourClassifier.from_config(table)


def reference_detect(clf: ColourClassifier, image: np.ndarray, camera, altitude_m=None):
    """Straightforward full-frame labelling (the fast path labels only the mask's bounding box)."""
    m, _ = clf.mask(image)
    n, _, stats, cents = cv2.connectedComponentsWithStats(m, connectivity=8)
    lo, hi = clf.area_limits(camera, altitude_m)
    h, w = m.shape
    out = []
    for k in range(1, n):
        x, y, bw, bh, area = stats[k]
        if not lo <= area <= hi:
            continue
        if x == 0 or y == 0 or x + bw == w or y + bh == h:
            continue
        out.append((cents[k], area))
    return out


def test_fast_detect_agrees_with_full_frame_reference() -> None:
    camera = CameraModel()
    renderer = SceneRenderer(camera, GroundScene(demo_roads(), seed=21), noise_sigma=3.0)
    clf = ColourClassifier()
    rng = np.random.default_rng(5)
    seen = 0
    for _ in range(25):
        case = random_case(rng, camera)
        img = renderer.render(case.pose, case.target_ne, case.heading, rng)
        for alt in (case.pose.altitude_m, None):
            fast = clf.detect(img, camera, alt)
            ref = reference_detect(clf, img, camera, alt)
            assert len(fast) == len(ref)
            for d, (c, a) in zip(fast, ref, strict=True):
                np.testing.assert_allclose(d.centroid_px, c, atol=1e-9)
                assert d.area_px == a
            seen += len(fast)
    assert seen >= 10
