"""`companion run` checkpoints (companion/live/checkpoint.py): the file format, the atomic write,
the refusals of a torn, foreign or mismatched checkpoint, the restore and the gap prediction."""

from __future__ import annotations

import json
import logging
import os
import zipfile
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from companion.cli import main
from companion.live.checkpoint import (
    FILENAME,
    MAX_GAP_STEP_S,
    MAX_GAP_STEPS,
    CheckpointWriter,
    LiveCheckpoints,
    Resume,
    capture,
    encode,
    read_checkpoint,
    write_atomic,
)
from companion.pipeline.builders import build_filter, build_motion, build_sensor
from companion.pipeline.config import load_companion_config
from companion.pipeline.tracker_loop import FrameTracker
from infotrack.bundled import SCENARIOS_DIR
from infotrack.config import UserError

DEMO = SCENARIOS_DIR / "demo.toml"


def tracker_for(cfg, seed: int = 7) -> tuple[FrameTracker, dict[str, np.random.Generator]]:
    """A tracker as `companion run` builds it, with the generators a checkpoint keeps."""
    filt_ss, snap_ss = np.random.SeedSequence(seed).spawn(2)
    pf = build_filter(cfg, build_motion(cfg), np.random.default_rng(filt_ss))
    tracker = FrameTracker(pf, build_sensor(cfg), cfg.classifier, cfg.camera)
    return tracker, {"filter": pf.rng, "snapshot": np.random.default_rng(snap_ss)}


def moved_tracker(cfg):
    """A tracker whose cloud has moved (and lost its equal weights) over 5 s of prediction."""
    tracker, rngs = tracker_for(cfg)
    for _ in range(5):
        tracker.pf.predict(1.0)
    w = np.linspace(-3.0, 0.0, tracker.pf.particles.n)
    tracker.pf.particles = type(tracker.pf.particles)(tracker.pf.particles.positions, w)
    tracker.time_s = 42.5
    return tracker, rngs


def engagement_record() -> dict:
    return {"state": "engaged", "history": [[1.0, "switching"], [1.5, "engaged"]]}


@pytest.fixture(scope="module")
def cfg():
    return load_companion_config(DEMO)


@pytest.fixture
def saved(cfg, tmp_path) -> Path:
    """A checkpoint of the demo config, seed 7, in its own run directory."""
    tracker, rngs = moved_tracker(cfg)
    run = tmp_path / "run1"
    run.mkdir()
    write_atomic(run / FILENAME, encode(capture(tracker, cfg, 7, rngs, engagement_record(), -3.2)))
    return run


def test_round_trip_restores_particles_generators_and_time_exactly(cfg, saved):
    original, rngs = moved_tracker(cfg)
    ckpt = read_checkpoint(saved / FILENAME, cfg, 7)
    assert ckpt.header["engagement"]["state"] == "engaged"
    assert ckpt.header["motion"] == {"kind": "RoadMotion", "v_nom_mps": 12.0, "var_per_s": 2.0}
    fresh, fresh_rngs = tracker_for(cfg, seed=99)  # another seed: everything must come back
    Resume(saved / FILENAME, ckpt).restore(fresh, fresh_rngs)
    assert fresh.time_s == 42.5
    np.testing.assert_array_equal(fresh.pf.particles.positions, original.pf.particles.positions)
    np.testing.assert_array_equal(fresh.pf.particles.log_weights, original.pf.particles.log_weights)
    for name in ("filter", "snapshot"):  # the random streams go on where they were
        np.testing.assert_array_equal(fresh_rngs[name].random(4), rngs[name].random(4))
    # an ordinary npz reader opens it too, without pickle
    with np.load(saved / FILENAME, allow_pickle=False) as z:
        np.testing.assert_array_equal(z["positions"], original.pf.particles.positions)


def test_the_gap_is_predicted_in_short_steps_as_the_filter_would_have(cfg, saved):
    original, _ = moved_tracker(cfg)
    resumed, rngs = tracker_for(cfg)
    resume = Resume(saved / FILENAME, read_checkpoint(saved / FILENAME, cfg, 7))
    resume.restore(resumed, rngs)
    resume.catch_up(resumed, 42.5 + 3.5)
    for dt in (1.0, 1.0, 1.0, 0.5):  # the same steps on the original filter, same stream
        original.pf.predict(dt)
    assert resume.catch_up_steps == 4 and MAX_GAP_STEP_S == 1.0
    assert resume.gap_s == pytest.approx(3.5) and resume.gap_clock == "autopilot"
    assert resumed.time_s == 46.0
    np.testing.assert_array_equal(resumed.pf.particles.positions, original.pf.particles.positions)
    long_gap, _ = tracker_for(cfg)
    hours = Resume(saved / FILENAME, read_checkpoint(saved / FILENAME, cfg, 7))
    hours.restore(long_gap, tracker_for(cfg)[1])
    hours.catch_up(long_gap, 42.5 + 7200.0)  # two hours: a bounded number of longer steps
    assert hours.catch_up_steps == MAX_GAP_STEPS and hours.gap_s == pytest.approx(7200.0)
    record = resume.record()
    assert record["filter_time_s"] == 42.5 and record["gap_s"] == pytest.approx(3.5)
    assert record["engagement_at_checkpoint"]["state"] == "engaged"


def test_an_autopilot_clock_behind_the_checkpoint_takes_the_local_gap(cfg, saved):
    """The autopilot rebooted during the gap: its clock restarted near 0."""
    resumed, rngs = tracker_for(cfg)
    resume = Resume(saved / FILENAME, read_checkpoint(saved / FILENAME, cfg, 7))
    resume.restore(resumed, rngs)
    before = resumed.pf.particles.positions.copy()
    resume.catch_up(resumed, 3.0)
    assert resume.gap_clock == "monotonic"  # same machine boot: the monotonic clock's gap
    assert 0.0 <= resume.gap_s < 60.0
    assert resumed.time_s == 3.0  # the filter takes the autopilot's new time base
    if resume.gap_s > 0:
        assert not np.array_equal(resumed.pf.particles.positions, before)


# --------------------------------------------------------------------------------- refusals
def refused(args: list[str], capsys) -> str:
    """`companion run` with ``args``: exit 2 and one error line (before any connection)."""
    base = ["run", "--connect", "udpin:127.0.0.1:9", "--video", "sim://127.0.0.1:9"]
    assert main([*base, *args]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: "), err
    assert "Traceback" not in err
    return err


def resume_args(tmp_path: Path, src: Path, *extra: str) -> list[str]:
    return [
        "--config",
        str(DEMO),
        "--seed",
        "7",
        "--resume",
        str(src),
        "--out",
        str(tmp_path / "r"),
        *extra,
    ]


def test_a_torn_checkpoint_is_refused(saved, tmp_path, capsys):
    path = saved / FILENAME
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])  # cut: a copy interrupted, a disk that lost a tail
    err = refused(resume_args(tmp_path, saved), capsys)
    assert str(path) in err and "torn or corrupt checkpoint" in err


def test_a_corrupted_byte_is_refused(saved, tmp_path, capsys):
    path = saved / FILENAME
    data = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = z.getinfo("positions.npy")
    at = info.header_offset + 30 + len(info.filename) + 200  # inside the stored array bytes
    data[at] ^= 0xFF
    path.write_bytes(bytes(data))
    err = refused(resume_args(tmp_path, saved), capsys)
    assert str(path) in err and "CRC mismatch in positions.npy" in err


def test_a_foreign_file_is_refused(tmp_path, capsys):
    run = tmp_path / "other"
    run.mkdir()
    np.savez(run / FILENAME, positions=np.zeros((3, 2)))  # an npz, not ours
    err = refused(resume_args(tmp_path, run), capsys)
    assert "not a companion checkpoint (no header.json)" in err
    with zipfile.ZipFile(run / FILENAME, "w") as z:
        z.writestr("header.json", json.dumps({"format": "someone-else", "version": 1}))
    assert "not a companion checkpoint (format 'someone-else')" in refused(
        resume_args(tmp_path, run), capsys
    )
    (run / FILENAME).write_text("particles: lots\n")
    assert "torn or corrupt checkpoint (not a whole zip" in refused(
        resume_args(tmp_path, run), capsys
    )


def test_another_format_version_is_refused(cfg, saved, tmp_path, capsys):
    ckpt = read_checkpoint(saved / FILENAME, cfg, 7)
    ckpt.header["version"] = 2
    write_atomic(saved / FILENAME, encode(ckpt))
    assert "checkpoint format version 2, this companion reads version 1" in refused(
        resume_args(tmp_path, saved), capsys
    )


def test_a_header_missing_what_the_resume_needs_is_refused(cfg, saved, tmp_path, capsys):
    good = read_checkpoint(saved / FILENAME, cfg, 7)
    for edit, needle in (
        (lambda h: h["rng"].pop("snapshot"), "generator 'snapshot'"),
        (lambda h: h["rng"]["filter"].update(bit_generator="MT19937"), "generator 'filter'"),
        (lambda h: h.pop("clock"), "(clock.monotonic_s None)"),
        (lambda h: h.update(filter_time_s="soon"), "(filter_time_s 'soon')"),
    ):
        header = json.loads(json.dumps(good.header))
        edit(header)
        write_atomic(saved / FILENAME, encode(type(good)(header, good.positions, good.log_weights)))
        err = refused(resume_args(tmp_path, saved), capsys)
        assert "torn or corrupt checkpoint" in err and needle in err, err


def test_a_checkpoint_of_another_config_or_seed_is_refused(saved, tmp_path, capsys):
    other = tmp_path / "other.toml"
    other.write_text(
        DEMO.read_text().replace("random_var_m2_per_s = 2.0", "random_var_m2_per_s = 3.0")
    )
    args = resume_args(tmp_path, saved)
    args[1] = str(other)
    err = refused(args, capsys)
    assert f"{saved / FILENAME}: written with another config ([tracker] differ" in err
    assert str(other) in err
    # a sim-only key (the target's true speed) is not the companion's config: accepted
    ok = tmp_path / "truth-only.toml"
    ok.write_text(DEMO.read_text().replace('name = "demo"', 'name = "demo-renamed"'))
    assert read_checkpoint(saved / FILENAME, load_companion_config(ok), 7).header["seed"] == 7
    args = resume_args(tmp_path, saved)
    args[3] = "8"
    assert "written by a run with --seed 7, this one has --seed 8" in refused(args, capsys)


def test_missing_checkpoint_and_out_equal_to_resume_are_refused(saved, tmp_path, capsys):
    empty = tmp_path / "empty"
    empty.mkdir()
    assert "no checkpoint there" in refused(resume_args(tmp_path, empty), capsys)
    args = resume_args(tmp_path, saved)
    args[args.index("--out") + 1] = str(saved)
    assert "is the --resume directory" in refused(args, capsys)
    assert "--checkpoint-s -1.0: must be >= 0" in refused(
        ["--config", str(DEMO), "--checkpoint-s", "-1", "--out", str(tmp_path / "x")], capsys
    )
    assert not (tmp_path / "r").exists()  # refused before the run directory was made


# ------------------------------------------------------------------------------------ writing
def test_a_failed_write_leaves_the_previous_checkpoint_whole(cfg, saved, monkeypatch):
    path = saved / FILENAME
    before = path.read_bytes()
    tracker, rngs = moved_tracker(cfg)
    tracker.time_s = 99.0
    data = encode(capture(tracker, cfg, 7, rngs, None, None))

    def no_room(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", no_room)
    with pytest.raises(OSError):
        write_atomic(path, data)
    assert path.read_bytes() == before and not (saved / (FILENAME + ".tmp")).exists()
    monkeypatch.undo()
    write_atomic(path, data)
    assert read_checkpoint(path, cfg, 7).filter_time_s == 99.0


def test_the_writer_counts_failures_warns_once_and_goes_on(cfg, tmp_path, caplog):
    tracker, rngs = moved_tracker(cfg)
    ckpt = capture(tracker, cfg, 7, rngs, None, None)
    missing = tmp_path / "gone"  # the run directory disappeared (unmounted, removed)
    writer = CheckpointWriter(missing, 2.0)
    with caplog.at_level(logging.WARNING, logger="companion.live.checkpoint"):
        writer.offer(ckpt)
        writer.close(ckpt)
    s = writer.summary()
    assert s["written"] == 0 and s["write_errors"] >= 1 and s["last_error"]
    assert len([r for r in caplog.records if "cannot write the checkpoint" in r.message]) == 1
    good = CheckpointWriter(tmp_path, 2.0)
    assert [good.due(t) for t in (0.0, 1.0, 1.9, 2.0, 2.5, 7.3, 8.0)] == [
        True, False, False, True, False, True, False,
    ]  # fmt: skip
    good.offer(ckpt)
    good.close()
    assert good.summary()["written"] == 1 and good.summary()["last_filter_time_s"] == 42.5
    assert read_checkpoint(tmp_path / FILENAME, cfg, 7).filter_time_s == 42.5
    off = CheckpointWriter(tmp_path / "never", 0.0)
    assert not off.due(0.0) and off.summary()["path"] is None


def test_nothing_is_captured_before_the_first_frame(cfg):
    tracker, rngs = tracker_for(cfg)
    assert capture(tracker, cfg, 7, rngs, None, None) is None
    args = SimpleNamespace(checkpoint_s=2.0, resume=None, out="x", seed=7)
    assert LiveCheckpoints(args, cfg).summary() == {"resumed_from": None, "checkpoints": None}
    with pytest.raises(UserError, match="--checkpoint-s nan"):
        LiveCheckpoints(
            SimpleNamespace(checkpoint_s=float("nan"), resume=None, out="x", seed=7), cfg
        )
