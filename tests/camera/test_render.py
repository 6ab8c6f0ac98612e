"""Renderer: determinism, seamless tiles, roads where the network says, sub-pixel target, sky,
bounded memory, lens distortion, configuration errors."""

from __future__ import annotations

import math

import numpy as np
import pytest

from camera.evaluate import demo_roads
from camera.geometry import CameraModel, Pose
from camera.ground import GroundScene
from camera.render import SceneRenderer
from camera.target import TargetAppearance
from infotrack.config import ConfigError
from infotrack.roads import Road, RoadNetwork

STRAIGHT_ROAD = RoadNetwork([Road(np.array([[-1000.0, 30.0], [1000.0, 30.0]]), False, "both", 8.0)])


def quiet_renderer(camera: CameraModel | None = None, **kw) -> SceneRenderer:
    scene = GroundScene(kw.pop("roads", STRAIGHT_ROAD), seed=kw.pop("seed", 1), **kw)
    return SceneRenderer(camera or CameraModel(), scene, noise_sigma=0.0)


def test_same_seed_same_frame_other_seed_other_frame() -> None:
    pose = Pose([10.0, 5.0, -120.0], 0.2, 0.05, 0.7)
    a = quiet_renderer(seed=3).render(pose, np.array([12.0, 3.0]), 0.3)
    b = quiet_renderer(seed=3).render(pose, np.array([12.0, 3.0]), 0.3)
    c = quiet_renderer(seed=4).render(pose, np.array([12.0, 3.0]), 0.3)
    np.testing.assert_array_equal(a, b)
    assert np.mean(np.abs(a.astype(int) - c)) > 5.0
    # noise comes only from the rng, reproducibly
    r = SceneRenderer(CameraModel(), GroundScene(STRAIGHT_ROAD, seed=3), noise_sigma=3.0)
    n1 = r.render(pose, None, 0.0, np.random.default_rng(7))
    n2 = r.render(pose, None, 0.0, np.random.default_rng(7))
    n3 = r.render(pose, None, 0.0, np.random.default_rng(8))
    np.testing.assert_array_equal(n1, n2)
    assert not np.array_equal(n1, n3)
    assert abs(float(np.std(n1.astype(float) - r.render(pose, None))) - 3.0) < 0.5


def test_tiles_join_without_seams() -> None:
    scene = GroundScene(RoadNetwork([]), seed=5, distractors=False)
    for level in (0, 2):
        m = scene.mosaic(level, 0, 1, 0, 1).astype(float)
        t = scene.tile_px
        seam_cols = np.abs(m[:, t] - m[:, t - 1]).mean()
        seam_rows = np.abs(m[t] - m[t - 1]).mean()
        inner = np.abs(np.diff(m[:, t // 2 - 20 : t // 2 + 20], axis=1)).mean()
        assert seam_cols < 1.5 * inner and seam_rows < 1.5 * inner


def test_roads_are_drawn_where_the_network_says() -> None:
    r = quiet_renderer(distractors=False)
    pose = Pose([0.0, 30.0, -100.0])  # straight above the road centreline (east = 30)
    img = r.render(pose, None)
    col = img[:, 319:321].reshape(-1, 3).astype(float)
    np.testing.assert_allclose(col.mean(axis=0), [92, 94, 98], atol=6.0)  # asphalt grey
    # 4 m off the centreline is road, 6 m is not (width 8 m), at this scale
    px, _ = r.camera.project(pose, np.array([[0.0, 30.0 + 3.5], [0.0, 30.0 + 6.0]]))
    on, off = (img[round(p[1]), round(p[0])].astype(float) for p in px)
    assert np.abs(on - [92, 94, 98]).max() < 12 and np.abs(off - [92, 94, 98]).max() > 15


@pytest.mark.parametrize("shift_m", [0.0, 0.013, 0.031, 0.047])
def test_target_centroid_is_sub_pixel_accurate(shift_m: float) -> None:
    r = quiet_renderer(distractors=False)
    pose = Pose([200.0, -300.0, -150.0], 0.0, 0.0, 0.4)
    target = np.array([203.0 + shift_m, -296.0 + 0.5 * shift_m])
    base = r.render(pose, None).astype(float)
    img = r.render(pose, target, 1.1).astype(float)
    w = np.abs(img - base).sum(axis=2)
    ys, xs = np.mgrid[: w.shape[0], : w.shape[1]]
    centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    truth, _ = r.camera.project(pose, target[None, :])
    # the blended colour difference depends on the background a little; coverage is exact
    np.testing.assert_allclose(centroid, truth[0], atol=0.08)


def test_target_coverage_area_is_exact() -> None:
    r = quiet_renderer(distractors=False)
    r.scene = GroundScene(RoadNetwork([]), seed=1, distractors=False)
    pose = Pose([0.0, 0.0, -100.0])
    img = np.zeros((480, 640, 3), np.uint8)
    r.draw_target(img, pose, np.array([1.0, 2.0]), 0.3)
    red = img[:, :, 2].astype(float) / 255.0  # colour (0, 90, 255): red channel = coverage
    fx = r.camera.K[0, 0]
    expected = 4.5 * 2.0 * (fx / 100.0) ** 2
    assert red.sum() == pytest.approx(expected, rel=0.01)


def test_sky_where_rays_miss_the_ground() -> None:
    r = quiet_renderer()
    pose = Pose([0.0, 0.0, -150.0], math.radians(84.0), 0.0, 0.0)
    img = r.render(pose, None)
    u, v = np.meshgrid(np.arange(640), np.arange(480))
    rays = r.camera.pixel_ray(pose, np.column_stack([u.ravel(), v.ravel()])).reshape(480, 640, 3)
    sky = img[rays[..., 2] < -0.01]
    ground = img[rays[..., 2] > 0.05]
    assert len(sky) > 1000 and len(ground) > 1000
    np.testing.assert_array_equal(sky, np.broadcast_to([235, 206, 170], sky.shape))
    assert not np.all(ground == [235, 206, 170], axis=1).any()
    # looking straight up: all sky
    up = r.render(Pose([0.0, 0.0, -150.0], math.pi, 0.0, 0.0), np.array([0.0, 0.0]))
    assert np.all(up == [235, 206, 170])


def test_memory_is_bounded_over_a_2km_area() -> None:
    scene = GroundScene(demo_roads(), seed=2, tile_cache_mb=8.0)
    r = SceneRenderer(CameraModel(), scene)
    rng = np.random.default_rng(0)
    for _ in range(40):
        pos = rng.uniform(-1000.0, 1000.0, 2)
        r.render(Pose([*pos, -rng.uniform(100.0, 200.0)], 0.3, 0.0, rng.uniform(-3, 3)), None)
    tile_bytes = scene.tile_px**2 * 3
    assert scene.tiles_generated > scene.cache_tiles
    assert len(scene._tiles) <= scene.cache_tiles <= 8 * 2**20 // tile_bytes
    # an oblique view reaching 2 km away uses a coarser level, not a huge mosaic
    r.max_range_m = 2000.0
    r.render(Pose([0.0, 0.0, -150.0], math.radians(80.0), 0.0, 0.0), None)
    assert r._mosaic_key[0] > 0 and max(r._mosaic.shape[:2]) <= 2048 + 2 * scene.tile_px


def test_distorted_render_places_target_where_project_says() -> None:
    cam = CameraModel(dist=[-0.2, 0.03, 0.0, 0.0, 0.0], hfov_rad=math.radians(90.0))
    r = SceneRenderer(cam, GroundScene(RoadNetwork([]), seed=1, distractors=False), noise_sigma=0)
    pose = Pose([0.0, 0.0, -120.0], 0.0, 0.0, 0.0)
    # a target near the image corner, where distortion moves it most
    target, _ = cam.back_project(pose, np.array([[560.0, 80.0]]))
    base = r.render(pose, None).astype(float)
    w = np.abs(r.render(pose, target[0], 0.0).astype(float) - base).sum(axis=2)
    ys, xs = np.mgrid[: w.shape[0], : w.shape[1]]
    centroid = np.array([(w * xs).sum(), (w * ys).sum()]) / w.sum()
    np.testing.assert_allclose(centroid, [560.0, 80.0], atol=0.6)
    ideal = CameraModel(
        hfov_rad=math.radians(90.0)
    )  # without distortion the target would be elsewhere
    p_ideal, _ = ideal.project(pose, target)
    assert np.linalg.norm(p_ideal[0] - [560.0, 80.0]) > 10.0


def test_target_corners() -> None:
    box = TargetAppearance(4.0, 2.0).corners(np.array([10.0, 20.0]), math.pi / 2)  # east
    np.testing.assert_allclose(box.mean(axis=0), [10.0, 20.0])
    np.testing.assert_allclose(np.ptp(box, axis=0), [2.0, 4.0], atol=1e-12)


@pytest.mark.parametrize(
    "table, match",
    [
        ({"texel_m": 0.0}, "render.texel_m"),
        ({"sky_bgr": [1, 2]}, "render.sky_bgr"),
        ({"target": {"colour_bgr": [0, 90, 300]}}, "render.target.colour_bgr"),
        ({"target": {"length": 3}}, "unknown key 'render.target.length'"),
        ({"noise": 1}, "unknown key 'render.noise'"),
    ],
)
def test_render_config_errors_name_the_key(table, match) -> None:
    with pytest.raises(ConfigError, match=match):
        SceneRenderer.from_config(CameraModel(), STRAIGHT_ROAD, table)


def test_render_from_config() -> None:
    r = SceneRenderer.from_config(
        CameraModel(),
        STRAIGHT_ROAD,
        {"seed": 9, "noise_sigma": 0.0, "target": {"length_m": 6.0, "colour_bgr": [255, 0, 0]}},
    )
    assert r.scene.seed == 9 and r.target.length_m == 6.0 and r.target.colour_bgr == (255, 0, 0)


def test_tile_noise_matches_the_interpolation_matrix_reference() -> None:
    """The gather-based value noise equals the plain smoothstep matrix product A_n V A_e^T."""
    from camera.noise import hash_uniform, interp_matrix

    scene = GroundScene(RoadNetwork([]), seed=8)
    north, east = scene.texel_centres(0, -3, 5)
    for salt, spacing in ((1, 70.0), (3, 7.0), (4, 0.9)):
        an, kn = interp_matrix(north, spacing)
        ae, ke = interp_matrix(east, spacing)
        gi, gj = np.meshgrid(
            np.arange(an.shape[1]) + kn, np.arange(ae.shape[1]) + ke, indexing="ij"
        )
        ref = an @ (hash_uniform(8, salt, gi, gj) - 0.5) @ ae.T
        np.testing.assert_allclose(scene._noise(north, east, salt, spacing), ref, atol=1e-5)


def test_inset_convex_moves_edges_inward_for_either_orientation() -> None:
    from camera.render import _inset_convex

    quad = np.array([[0.0, 0.0], [10.0, 1.0], [9.0, 5.0], [-1.0, 4.0]])
    for poly in (quad, quad[::-1]):
        inner = _inset_convex(poly, 0.5)
        for k in range(4):  # each inset edge is parallel to, and 0.5 inside, its original
            a, b = poly[k], poly[(k + 1) % 4]
            e = (b - a) / np.linalg.norm(b - a)
            for v in (inner[k], inner[(k + 1) % 4]):
                dist = abs(e[0] * (v - a)[1] - e[1] * (v - a)[0])
                assert dist == pytest.approx(0.5, abs=1e-12)
        assert np.all(
            np.linalg.norm(inner - poly.mean(axis=0), axis=1)
            < np.linalg.norm(poly - poly.mean(axis=0), axis=1)
        )


def test_levelling_mount_renders_the_level_view_of_a_banked_aircraft() -> None:
    cam = CameraModel(hfov_rad=math.radians(50.0), stabilise="level")
    r = quiet_renderer(cam)
    target = np.array([20.0, 25.0])
    banked = r.render(Pose([0.0, 0.0, -120.0], 0.4, 0.05, 0.3), target, 0.3)
    flat = r.render(Pose([0.0, 0.0, -120.0], 0.0, 0.0, 0.3), target, 0.3)
    np.testing.assert_array_equal(banked, flat)
    fixed = quiet_renderer().render(Pose([0.0, 0.0, -120.0], 0.4, 0.05, 0.3), target, 0.3)
    assert not np.array_equal(fixed, quiet_renderer().render(Pose([0.0, 0.0, -120.0]), target))
