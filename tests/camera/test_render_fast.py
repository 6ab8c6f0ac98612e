"""The renderer's fast path (four-channel warp into a reused frame, in-place post-processing,
culls of the sky and of a target out of view, distractor boxes in one array operation) against
the reference path it replaced: equal pixel for pixel, and so equal detections."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera.classify import ColourClassifier
from camera.evaluate import demo_roads
from camera.geometry import CameraModel, Pose
from camera.gimbal import GimbalAttitude
from camera.ground import MAX_MOSAIC, GroundScene
from camera.render import SceneRenderer
from camera.target import TargetAppearance, box_corners

CAMERA = CameraModel()  # 640 x 480, 24 deg across, as the bundled scenarios

POSES = {
    "level": Pose([0.0, 0.0, -150.0], 0.0, 0.0, 0.7),
    "banked": Pose([120.0, -80.0, -150.0], math.radians(30.0), 0.05, 2.0),
    "oblique, coarser level": Pose([40.0, 300.0, -150.0], math.radians(70.0), 0.0, -1.2),
    "oblique, large mosaic": Pose([40.0, 300.0, -150.0], math.radians(78.0), 0.0, -1.2),
    "horizon in view": Pose([0.0, 0.0, -150.0], math.radians(84.0), 0.0, 0.0),
    "looking up": Pose([0.0, 0.0, -150.0], math.pi, 0.0, 0.0),
    "low, on a tile corner": Pose([64.0, 128.0, -40.0], -0.2, 0.1, 3.0),
    "gimbal looking ahead": Pose([-50.0, 20.0, -150.0], 0.3, 0.0, 1.0).with_gimbal(
        GimbalAttitude(pitch=math.radians(-50.0), yaw=0.5)
    ),
}


def renderers(camera: CameraModel = CAMERA, **kw) -> tuple[SceneRenderer, SceneRenderer]:
    """(fast, reference) renderers of the same world, each over its own tiles."""
    cache_mb = kw.pop("tile_cache_mb", 64.0)

    def make(reference: bool) -> SceneRenderer:
        scene = GroundScene(demo_roads(), seed=7, tile_cache_mb=cache_mb, reference=reference)
        return SceneRenderer(camera, scene, reference=reference, **kw)

    return make(False), make(True)


def assert_same_frames(fast, ref, pose, target_ne, heading=0.4, seed=3) -> np.ndarray:
    a = fast.render(pose, target_ne, heading, np.random.default_rng(seed))
    b = ref.render(pose, target_ne, heading, np.random.default_rng(seed))
    assert a.shape == b.shape == (fast.camera.height, fast.camera.width, 3)
    assert a.dtype == np.uint8
    np.testing.assert_array_equal(a, b)
    return a


def ground_under(camera: CameraModel, pose: Pose, pixel: tuple[float, float]) -> np.ndarray:
    ground, ok = camera.back_project(pose, np.array([pixel]))
    assert ok[0]
    return ground[0]


@pytest.mark.parametrize("name", list(POSES))
def test_fast_frames_equal_the_reference_with_and_without_the_target(name: str) -> None:
    fast, ref = renderers(noise_sigma=2.0, exposure_jitter=0.1)
    pose = POSES[name]
    targets = [None, pose.position_ned[:2] + np.array([5000.0, 0.0])]  # none, far out of view
    if name != "looking up":
        targets.append(ground_under(CAMERA, pose, (320.0, 400.0)))  # in view
    frames = [assert_same_frames(fast, ref, pose, target) for target in targets]
    np.testing.assert_array_equal(frames[0], frames[1])  # the far target is not drawn
    if len(frames) == 3:  # the target in view is drawn
        assert np.any(frames[2] != frames[0])
    R, _ = CAMERA.world_to_camera(pose)
    assert fast._sky_in_view(R) == (name in ("horizon in view", "looking up"))
    if name == "looking up":  # no ground at all: haze and sky, drawn the same
        assert fast._mosaic_key is None
    if name == "oblique, coarser level":
        assert fast._mosaic_key[0] > 0


def test_target_at_the_image_border_and_just_outside_it() -> None:
    """Around the cull's boundary (the image grown by 3 px, the box's half-diagonal beyond)."""
    fast, ref = renderers(noise_sigma=0.0)
    pose = POSES["banked"]
    culled = drawn = 0
    for px in [(-30.0, 240.0), (-9.0, 100.0), (-4.0, 240.0), (0.0, 10.0), (2.0, 470.0),
               (320.0, -12.0), (320.0, -6.0), (639.0, 479.0), (643.0, 200.0), (650.0, 300.0),
               (660.0, 50.0), (400.0, 486.0), (400.0, 495.0), (700.0, 530.0)]:  # fmt: skip
        target = ground_under(CAMERA, pose, px)
        for heading in (0.0, 0.8, 2.0):
            img = assert_same_frames(fast, ref, pose, target, heading)
            R, C = CAMERA.world_to_camera(pose)
            if fast._target_may_show(R, C, target):
                drawn += 1
            else:
                culled += 1
                np.testing.assert_array_equal(img, fast.render(pose, None, 0.0))
    assert culled >= 6 and drawn >= 15  # both sides of the boundary were exercised


def test_fast_frames_equal_the_reference_across_tile_cache_evictions() -> None:
    """A 1.2 km flight with an 8 MB cache (42 tiles): tiles are evicted and made again."""
    fast, ref = renderers(noise_sigma=2.0, tile_cache_mb=8.0)
    rng = np.random.default_rng(11)
    for k in range(45):
        pose = Pose(
            [-600.0 + 27.0 * k, 300.0 * math.sin(k / 7.0), -rng.uniform(90.0, 200.0)],
            rng.uniform(-0.5, 0.5),
            rng.uniform(-0.1, 0.1),
            rng.uniform(-3.0, 3.0),
        )
        target = ground_under(CAMERA, pose, tuple(rng.uniform([0, 0], [640, 480])))
        assert_same_frames(fast, ref, pose, target if k % 3 else None, seed=k)
    for r in (fast, ref):
        assert r.scene.tiles_generated > r.scene.cache_tiles
        assert len(r.scene._tiles) <= r.scene.cache_tiles
    assert fast.scene.tiles_generated == ref.scene.tiles_generated  # the cache saw the same uses


def test_mosaic_reuse_with_a_cache_smaller_than_the_mosaic() -> None:
    """A 4-tile cache under 6- to 9-tile mosaics: tiles kept in the previous mosaic but evicted
    from the cache are made again, exactly as the reference path does."""
    fast, ref = renderers(noise_sigma=0.0, tile_cache_mb=0.5)
    assert fast.scene.cache_tiles == 4
    for k in range(12):  # slow drift: each mosaic overlaps the one before
        pose = Pose([10.0 * k, 6.0 * k, -400.0], 0.05 * k, 0.0, 0.3)
        assert_same_frames(fast, ref, pose, None)
        key = fast._mosaic_key
        assert (key[2] - key[1] + 1) * (key[4] - key[3] + 1) > fast.scene.cache_tiles
    assert fast.scene.tiles_generated == ref.scene.tiles_generated
    assert list(fast.scene._tiles) == list(ref.scene._tiles)  # the same LRU order


def test_fast_frames_equal_the_reference_with_distortion_blur_and_exposure() -> None:
    cam = CameraModel(dist=[-0.2, 0.03, 0.0, 0.0, 0.0], hfov_rad=math.radians(90.0))
    fast, ref = renderers(
        cam, noise_sigma=3.0, blur_sigma_px=0.7, exposure_gain=1.3, exposure_jitter=0.2
    )
    for name in ("level", "banked", "horizon in view"):
        pose = POSES[name]
        assert_same_frames(fast, ref, pose, ground_under(cam, pose, (560.0, 300.0)))


def test_a_frame_is_the_callers_own() -> None:
    """The fast path draws in a reused buffer; the frame it returns must not change after."""
    fast, _ = renderers(noise_sigma=2.0)
    first = fast.render(POSES["level"], None, 0.0, np.random.default_rng(1))
    kept = first.copy()
    fast.render(POSES["banked"], None, 0.0, np.random.default_rng(2))
    np.testing.assert_array_equal(first, kept)


def test_fast_distractor_drawing_equals_the_reference_tiles() -> None:
    fast = GroundScene(demo_roads(), seed=4, distractor_density_per_ha=40.0)
    ref = GroundScene(demo_roads(), seed=4, distractor_density_per_ha=40.0, reference=True)
    drawn = 0
    for level in (0, 1, 2):
        for i in range(-3, 3):
            for j in range(-3, 3):
                a, b = fast.tile(level, i, j), ref.tile(level, i, j)
                np.testing.assert_array_equal(a, b)
                drawn += int(np.any(a != GroundScene(demo_roads(), seed=4, distractors=False)
                                    .tile(level, i, j)))  # fmt: skip
    assert drawn >= 50  # the tiles had distractors on them


def test_box_corners_equal_the_target_corners_bit_for_bit() -> None:
    rng = np.random.default_rng(0)
    n = 200
    centres = rng.uniform(-2000.0, 2000.0, (n, 2))
    headings = rng.uniform(-math.pi, math.pi, n)
    lengths, widths = rng.uniform(0.2, 16.0, n), rng.uniform(0.2, 14.0, n)
    boxes = box_corners(centres, headings, lengths, widths)
    for k in range(n):
        ref = TargetAppearance(lengths[k], widths[k]).corners(centres[k], headings[k])
        np.testing.assert_array_equal(boxes[k], ref)


def test_detections_on_fast_frames_equal_those_on_reference_frames() -> None:
    fast, ref = renderers(noise_sigma=2.0, blur_sigma_px=0.5)
    clf = ColourClassifier()
    found = 0
    for k, name in enumerate(("level", "banked", "low, on a tile corner")):
        pose = POSES[name]
        target = ground_under(CAMERA, pose, (250.0 + 40 * k, 200.0))
        a = fast.render(pose, target, 1.0, np.random.default_rng(k))
        b = ref.render(pose, target, 1.0, np.random.default_rng(k))
        da = clf.detect(a, CAMERA, pose.altitude_m)
        db = clf.detect(b, CAMERA, pose.altitude_m)
        assert len(da) == len(db)
        for x, y in zip(da, db, strict=True):
            np.testing.assert_array_equal(x.centroid_px, y.centroid_px)
            np.testing.assert_array_equal(x.bearing, y.bearing)
            assert (x.area_px, x.score) == (y.area_px, y.score)
        found += len(da)
    assert found >= 3


def test_cover_equals_its_array_formulation() -> None:
    """``GroundScene.cover`` works on floats (it runs once a frame); the tiles it names are those
    of the array expression it replaced, on random boxes, on tile boundaries too."""
    scene = GroundScene(demo_roads(), seed=1)
    rng = np.random.default_rng(5)
    for _ in range(20000):
        lo = rng.uniform(-3000.0, 3000.0, 2) * rng.choice([1.0, 1e-3])
        if rng.random() < 0.3:
            lo = np.round(lo / 64.0) * 64.0
        hi = lo + rng.uniform(0.0, 1500.0, 2) * rng.choice([1.0, 0.01])
        extent = float(np.max(hi - lo))
        level = max(0, math.ceil(math.log2(max(extent / (MAX_MOSAIC * scene.texel_m), 1e-9))))
        size = scene.tile_size_m(level)
        i0, j0 = np.floor(lo / size).astype(int)
        i1, j1 = np.floor(hi / size).astype(int)
        assert scene.cover(lo, hi) == (level, i0, i1, j0, j1)
