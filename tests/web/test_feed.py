"""The web view's feed: what a snapshot holds, the thinning, the newest-wins counters, the overlay
JPEG and the realised cost, from real camera, pose, particle and FrameResult objects."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from companion.pipeline.plots import realised_cost
from companion.tracking.particles import ParticleSet
from companion.web.shapes import pack_particles, thin_particles, unpack_particles
from tests.web.frames import (
    CFG,
    image_at,
    make_feed,
    particles_at,
    plan_record,
    pose_at,
    publish,
    result_for,
)


def test_a_snapshot_holds_the_frame_the_plan_and_the_health():
    feed = make_feed()
    t = publish(feed, 0)
    feed.plan(plan_record(t))
    link = {"packets": 10}
    feed.health(link, {"received": 3}, {"frames_no_pose": 1})
    link["packets"] = 99  # the caller's dict changes later: the feed kept its own copy
    feed.truth(t, (11.0, 99.0))
    snap = feed.snapshot()
    json.dumps(snap, allow_nan=False)  # what the page parses: no NaN, no numpy

    pose, ps = pose_at(t), particles_at(t, seed=0)
    assert snap["frame"] == 1 and snap["time_s"] == t and snap["engagement"] == "advisory"
    assert snap["uav"]["ne"] == pytest.approx(pose.position_ned[:2], abs=0.05)
    assert snap["uav"]["alt_m"] == pytest.approx(120.0)
    fp = CFG.camera.footprint(pose).polygon
    assert len(fp) >= 3
    assert np.asarray(snap["footprint"]) == pytest.approx(fp, abs=0.05)
    parts = unpack_particles(snap["particles"])
    assert len(parts["n"]) == snap["particles"]["count"] == ps.n == parts["total"]
    est = snap["estimate"]
    assert est["ne"] == pytest.approx(ps.mean(), abs=0.01)
    axes = 2.0 * np.sqrt(np.linalg.eigvalsh(ps.cov()))[::-1]
    assert est["axes_m"] == pytest.approx(axes, abs=0.01)
    ring = np.asarray(est["ellipse"]) - ps.mean()  # every vertex on the 2-sigma contour
    m2 = np.einsum("ij,jk,ik->i", ring, np.linalg.inv(ps.cov()), ring)
    assert m2 == pytest.approx(4.0, rel=0.02)
    assert snap["detections"]["count"] == 1 and snap["detections"]["used"]
    plan = snap["plan"]
    assert plan["best"] == 0 and plan["p_detect"] == pytest.approx([0.2, 0.3, 0.4, 0.5, 0.6])
    assert len(plan["path"]) == 7
    assert snap["costs"]["predicted"] == [30.0] and snap["costs"]["bound"] == [1.5]
    assert snap["health"]["link"] == {"packets": 10}
    assert snap["truth"]["ne"] == [11.0, 99.0]
    assert snap["feed"]["frames_published"] == 1 and snap["feed"]["snapshots_served"] == 1
    assert feed.scene()["roads"][0]["points"][0] == [0.0, 0.0]


def test_nan_entropy_and_a_plan_without_costs_are_json_safe():
    feed = make_feed()
    ps = particles_at(0.0)
    feed.frame(1.0, image_at(0), pose_at(1.0), result_for(1.0, ps, float("nan")), ps, None)
    rec = {"kind": "plan", "time_s": 1.0, "sequence": [0.1], "plan_ms": float("nan")}
    feed.plan(rec)  # the proportional controller: no candidates, no predicted cost
    snap = feed.snapshot()
    json.dumps(snap, allow_nan=False)
    assert snap["entropy"]["h"] == [None] and snap["detections"]["entropy"] is None
    assert snap["plan"]["p_detect"] == [] and snap["costs"]["t"] == []


def test_thinning_keeps_at_most_max_points_and_follows_the_weights():
    rng = np.random.default_rng(1)
    n, heavy = 20_000, 200
    pos = rng.normal(0.0, 50.0, size=(n, 2))
    lw = np.full(n, -20.0)
    lw[:heavy] = 0.0  # 1 % of the particles carry almost all the weight
    thin = thin_particles(ParticleSet(pos, lw), 500)
    kept = np.column_stack([thin["n"], thin["e"]])
    assert len(kept) <= 500 and thin["total"] == n
    is_heavy = np.isin(kept.round(1), pos[:heavy].round(1)).all(axis=1)
    assert is_heavy.sum() >= 0.9 * heavy  # the heavy particles are (nearly) all there
    assert (~is_heavy).sum() <= 5  # the light ones mostly gone
    assert kept == pytest.approx(np.round(kept, 1))  # 0.1 m
    # a small set is sent whole, alpha = w / max w
    few = thin_particles(ParticleSet(pos[:3], np.log([0.5, 0.25, 0.25])), 500)
    assert few["a"] == pytest.approx([1.0, 0.5, 0.5])


def test_the_feed_thins_to_its_max_particles():
    feed = make_feed(max_particles=300)
    ps = particles_at(0.0, n=5000)
    feed.frame(1.0, image_at(0), pose_at(1.0), result_for(1.0, ps), ps, None)
    assert 0 < len(unpack_particles(feed.snapshot()["particles"])["n"]) <= 300


def test_frames_replaced_before_any_consumer_took_them_are_superseded():
    feed = make_feed()
    for k in range(5):
        publish(feed, k)
    assert feed.counters["frames_published"] == 5
    assert feed.counters["frames_superseded"] == 4  # nobody looked at frames 1-4
    feed.snapshot()  # takes frame 5
    publish(feed, 5)
    assert feed.counters["frames_superseded"] == 4
    assert feed.overlay_jpeg() is not None  # takes frame 6
    publish(feed, 6)
    assert feed.counters["frames_superseded"] == 4
    publish(feed, 7)
    assert feed.counters["frames_superseded"] == 5


def test_the_overlay_is_encoded_once_per_frame_and_decodes_to_the_camera_size():
    feed = make_feed()
    assert feed.overlay_jpeg() is None
    publish(feed, 0)
    first = feed.overlay_jpeg()
    again = feed.overlay_jpeg()
    assert first == again and first[0] == 1
    assert feed.counters["jpeg_encoded"] == 1 and feed.counters["jpeg_reused"] == 1
    img = cv2.imdecode(np.frombuffer(first[1], np.uint8), cv2.IMREAD_COLOR)
    assert img.shape == (CFG.camera.height, CFG.camera.width, 3)
    publish(feed, 1)
    second = feed.overlay_jpeg()
    assert second[0] == 2 and second[1] != first[1]
    assert feed.counters["jpeg_encoded"] == 2


def test_the_realised_cost_appears_once_its_horizon_has_passed():
    feed = make_feed()  # demo: dt 1 s, horizon 6 steps
    dt, steps = CFG.planner["dt_s"], CFG.planner["horizon_steps"]
    publish(feed, 0)  # t = 100.0
    feed.plan(plan_record(100.0))
    times, entropy = [100.0], [5.0]
    for k in range(1, 60):  # up to t = 105.9: the horizon has not passed
        times.append(publish(feed, k))
        entropy.append(5.0 - 0.01 * k)
    assert feed.snapshot()["costs"]["realised"] == [None]
    for k in range(60, 65):
        times.append(publish(feed, k))
        entropy.append(5.0 - 0.01 * k)
    costs = feed.snapshot()["costs"]
    expected = realised_cost(np.array(times), np.array(entropy), 100.0, dt, steps)
    assert costs["realised"] == [pytest.approx(expected)]
    assert expected == pytest.approx(sum(5.0 - 0.1 * i for i in range(1, 7)))
    assert costs["predicted"] == [30.0]


def test_a_clock_restart_starts_the_histories_again():
    feed = make_feed()
    for k in range(20):
        publish(feed, k)
    assert len(feed.snapshot()["entropy"]["t"]) > 1
    for k in range(3):
        publish(feed, k, t0=0.0)  # a new replay, or an autopilot reboot
    snap = feed.snapshot()
    assert snap["entropy"]["t"][0] == 0.0 and snap["feed"]["history_restarts"] == 1
    assert len(snap["path"]) == 1


def test_a_snapshot_without_histories_leaves_only_the_series_out():
    feed = make_feed()
    for k in range(5):
        publish(feed, k)
    full, light = feed.snapshot(), feed.snapshot(histories=False)
    assert full["histories"] is True and light["histories"] is False
    assert {"path", "entropy", "costs"} <= set(full) and not {"path", "entropy", "costs"} & set(
        light
    )
    same = set(full) - {"path", "entropy", "costs", "histories", "feed"}
    assert {k for k in same if full[k] != light[k]} <= {"frame_age_s"}


def test_the_overlay_can_be_scaled_down_for_the_page():
    feed = make_feed()
    publish(feed, 0)
    _, jpeg = feed.overlay_jpeg(80, max_width=320)
    img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    assert img.shape[1] == 320 and img.shape[0] == round(CFG.camera.height * 320 / CFG.camera.width)
    assert feed.overlay_jpeg(80)[1] != jpeg  # full size is another encoding


def test_packed_particles_round_trip_to_float32():
    ps = particles_at(0.0, n=50)
    thin = thin_particles(ps, 2000)
    back = unpack_particles(pack_particles(thin))
    assert back["total"] == 50 and len(back["n"]) == 50
    for key in ("n", "e", "a"):
        assert np.allclose(back[key], thin[key], rtol=1e-6, atol=1e-3)
