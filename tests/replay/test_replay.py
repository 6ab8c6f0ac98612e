"""`companion replay` on a real recorded flight (flightsim --record + MAVProxy's tlog), on the same
data converted to DataFlash, and on damaged inputs: truncated, corrupted, gaps, jumps, misaligned.
Every damaged input either gives one clear error line (exit 2) or is processed partially with a
warning saying where; nothing crashes."""

from __future__ import annotations

import json
import math
import struct
from pathlib import Path

import numpy as np
import pytest
from pymavlink import mavutil

from companion.cli import main
from companion.pipeline.scoring import read_jsonl
from companion.replay.inputs import clean_series, read_frames_csv

from .conftest import SIM_S
from .dataflash import tlog_to_dataflash

MAX_RMS_M = 15.0


def replay(ds, out: Path, *extra: str, video=None, telemetry=None, frames="default", **kw):
    """Run `companion replay` in process; returns (rc, summary or None)."""
    argv = [
        "replay",
        "--video", str(video or ds.video),
        "--telemetry", str(telemetry or ds.tlog),
        "--config", str(kw.get("config", ds.tiny)),
        "--out", str(out),
        "--no-overlay", "--no-plots",
        *extra,
    ]  # fmt: skip
    if frames == "default":
        argv += ["--frames", str(ds.frames)]
    elif frames is not None:
        argv += ["--frames", str(frames)]
    rc = main(argv)
    path = out / "summary.json"
    return rc, (json.loads(path.read_text()) if rc == 0 and path.is_file() else None)


def lines_of(frames: Path) -> list[str]:
    """The data rows of a frames file."""
    return frames.read_text().splitlines()[1:]


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    errors = [line for line in err if line.startswith("error:")]
    assert len(errors) == 1, err
    assert "Traceback" not in "\n".join(err)
    return errors[0]


def rewrite_tlog(src: Path, dst: Path, keep) -> int:
    """Copy a tlog keeping the records ``keep(msg)`` accepts (it may return a changed message's
    bytes); returns the records written."""
    conn = mavutil.mavlink_connection(str(src))
    n = 0
    with dst.open("wb") as fh:
        while True:
            m = conn.recv_match()
            if m is None:
                break
            out = keep(m)
            if out is False:
                continue
            buf = out if isinstance(out, bytes | bytearray) else m.get_msgbuf()
            fh.write(struct.pack(">Q", int(m._timestamp * 1e6) & ~3) + bytes(buf))
            n += 1
    conn.close()
    return n


# ------------------------------------------------------------------- the recorded flight
def test_replay_finds_and_tracks_the_target(dataset, tmp_path: Path) -> None:
    out = tmp_path / "r"
    argv = [
        "replay", "--video", str(dataset.video), "--telemetry", str(dataset.tlog),
        "--frames", str(dataset.frames), "--config", str(dataset.config),
        "--truth", str(dataset.truth), "--out", str(out),
    ]  # fmt: skip
    assert main(argv) == 0
    s = json.loads((out / "summary.json").read_text())
    n_video = len(dataset.frames.read_text().splitlines()) - 1
    assert s["frames_read"] == n_video
    assert s["frames_processed"] == n_video  # the log covers every frame
    assert s["frames_no_pose"] == 0 and s["warnings"] == []
    assert s["detections"] >= 10
    score = s["score"]
    assert score["acquired"]
    assert score["rms_position_error_m_after_acquisition"] <= MAX_RMS_M, score
    steps = read_jsonl(out / "steps.jsonl")
    assert len(steps) == s["frames_processed"]
    assert {"pose", "detections", "used", "estimate", "entropy", "update_ms"} <= set(steps[0])
    for name in ("track.png", "costs.png", "figure10.png", "overlay.mp4"):
        assert (out / name).stat().st_size > 1000, name


def test_same_seed_same_result_and_start_rate_alignment(dataset, tmp_path: Path) -> None:
    """--video-start + the video's rate gives the frames file's times, hence the same steps."""
    first_us = int(dataset.frames.read_text().splitlines()[1].split(",")[1])
    rc, a = replay(dataset, tmp_path / "a", "--seed", "3")  # 100 particles
    rc2, b = replay(
        dataset, tmp_path / "b", "--seed", "3", "--video-start", str(first_us * 1e-6), frames=None
    )
    assert rc == rc2 == 0
    sa = read_jsonl(tmp_path / "a" / "steps.jsonl")
    sb = read_jsonl(tmp_path / "b" / "steps.jsonl")
    assert [r["time_s"] for r in sa] == pytest.approx([r["time_s"] for r in sb], abs=1e-9)
    # the same seed gives the same estimates (the times differ in the last bit only)
    ma = np.array([r["estimate"]["mean_ne"] for r in sa])
    mb = np.array([r["estimate"]["mean_ne"] for r in sb])
    assert np.allclose(ma, mb, atol=1e-6)
    assert a["detections"] == b["detections"] > 0


def test_mavproxy_tlog_replays(dataset, tmp_path: Path) -> None:
    if dataset.mavproxy_tlog is None:
        pytest.fail("MAVProxy missing or it wrote no tlog: see mavproxy.log in the dataset dir")
    rc, s = replay(dataset, tmp_path / "mp", "--truth", str(dataset.truth),
                   telemetry=dataset.mavproxy_tlog, config=dataset.config)  # fmt: skip
    assert rc == 0
    assert s["telemetry_counts"]["attitude_samples"] > 100
    assert s["frames_processed"] >= 0.95 * s["frames_read"]
    assert s["score"]["acquired"]
    assert s["score"]["rms_position_error_m_after_acquisition"] <= MAX_RMS_M


def test_dataflash_bin_replays(dataset, tmp_path: Path) -> None:
    bin_path = tmp_path / "flight.bin"
    tlog_to_dataflash(dataset.tlog, bin_path, "ATT")
    rc, s = replay(
        dataset, tmp_path / "df", "--truth", str(dataset.truth), telemetry=bin_path,
        config=dataset.config,
    )  # fmt: skip
    assert rc == 0
    assert s["telemetry_kind"] == "dataflash"
    assert s["telemetry_counts"]["attitude_from"] == "ATT"
    assert s["frames_processed"] >= 0.95 * s["frames_read"]
    assert s["score"]["rms_position_error_m_after_acquisition"] <= MAX_RMS_M


def test_dataflash_ahr2_only_and_truncated(dataset, tmp_path: Path) -> None:
    """A log with AHR2 alone gives attitude and position; cut short, it is processed up to its
    end with a warning."""
    bin_path = tmp_path / "ahr2.bin"
    tlog_to_dataflash(dataset.tlog, bin_path, "AHR2")
    rc, s = replay(dataset, tmp_path / "a", telemetry=bin_path)
    assert rc == 0
    assert s["telemetry_counts"]["attitude_from"] == "AHR2"
    assert s["telemetry_counts"]["position_from"] == "AHR2"
    assert s["frames_processed"] >= 0.95 * s["frames_read"]
    cut = tmp_path / "cut.bin"
    data = bin_path.read_bytes()
    cut.write_bytes(data[: len(data) // 3 + 7])
    rc, s = replay(dataset, tmp_path / "c", telemetry=cut)
    assert rc == 0
    assert 0.2 * SIM_S < s["telemetry_span_s"][1] < 0.5 * SIM_S
    assert s["frames_after_log"] > 0
    assert any("video longer than the log" in w for w in s["warnings"])


def test_home_from_the_log_when_the_config_has_none(dataset, tmp_path: Path) -> None:
    """Without [home] the tlog's HOME_POSITION (and a .bin's ORGN) gives the same frame."""
    text = dataset.tiny.read_text()
    start, end = text.index("[home]"), text.index("[rates]")
    cfg = tmp_path / "nohome.toml"
    cfg.write_text(text[:start] + text[end:])
    rc, s = replay(dataset, tmp_path / "h", config=cfg)
    assert rc == 0 and s["home_source"] == "HOME_POSITION"
    bin_path = tmp_path / "flight.bin"
    tlog_to_dataflash(dataset.tlog, bin_path)
    rc, s2 = replay(dataset, tmp_path / "h2", config=cfg, telemetry=bin_path)
    assert rc == 0 and s2["home_source"] == "ORGN"
    ref = read_jsonl(tmp_path / "h" / "steps.jsonl")[-1]["pose"]["ned"]
    got = read_jsonl(tmp_path / "h2" / "steps.jsonl")[-1]["pose"]["ned"]
    assert np.allclose(ref, got, atol=0.5)


# ------------------------------------------------------------------------- damaged logs
def test_truncated_tlog_is_processed_up_to_its_end(dataset, work: Path, tmp_path: Path) -> None:
    data = (work / "flight.tlog").read_bytes()
    cut = work / "cut.tlog"
    cut.write_bytes(data[: len(data) // 2 + 5])  # mid-packet
    rc, s = replay(dataset, tmp_path / "o", telemetry=cut)
    assert rc == 0
    end = s["telemetry_span_s"][1]
    assert 0.3 * SIM_S < end < 0.7 * SIM_S
    assert s["frames_after_log"] > 0
    assert s["frames_processed"] + s["frames_no_pose"] == s["frames_read"]
    assert any(f"ends at t = {end:.2f} s" in w for w in s["warnings"]), s["warnings"]
    times = [r["time_s"] for r in read_jsonl(tmp_path / "o" / "steps.jsonl")]
    assert max(times) <= end + s["max_pose_gap_s"]  # never a pose beyond the log


def test_corrupted_tlog_bytes_lose_only_damaged_packets(
    dataset, work: Path, tmp_path: Path
) -> None:
    data = bytearray((work / "flight.tlog").read_bytes())
    rng = np.random.default_rng(5)
    for i in rng.integers(1000, len(data), 30):
        data[i] = (data[i] + 1 + int(rng.integers(0, 254))) % 256
    bad = work / "bad.tlog"
    bad.write_bytes(bytes(data))
    rc, s = replay(dataset, tmp_path / "o", telemetry=bad)
    assert rc == 0
    assert s["frames_processed"] >= 0.9 * s["frames_read"]
    assert s["telemetry_counts"]["attitude_samples"] >= 0.9 * SIM_S * 4


def test_heavily_corrupted_tlog_partial_or_clear_error(
    dataset, work: Path, tmp_path: Path, capsys
) -> None:
    data = bytearray((work / "flight.tlog").read_bytes())
    half = len(data) // 2
    rng = np.random.default_rng(9)
    data[half:] = rng.integers(0, 256, len(data) - half, dtype=np.uint8).tobytes()
    bad = work / "bad.tlog"
    bad.write_bytes(bytes(data))
    rc, s = replay(dataset, tmp_path / "o", telemetry=bad)
    assert rc == 0
    assert s["frames_after_log"] > 0
    assert any("ends at t =" in w for w in s["warnings"])


@pytest.mark.parametrize(
    ("content", "needle"),
    [
        (b"", "empty file"),
        (bytes(np.random.default_rng(1).integers(0, 256, 50000, dtype=np.uint8)), "no attitude"),
    ],
)
def test_unusable_telemetry_is_one_clear_error(
    dataset, tmp_path: Path, capsys, content: bytes, needle: str
) -> None:
    bad = tmp_path / "bad.tlog"
    bad.write_bytes(content)
    rc, _ = replay(dataset, tmp_path / "o", telemetry=bad)
    assert rc == 2
    line = one_line_error(capsys)
    assert str(bad) in line and needle in line


def test_telemetry_gap_frames_are_skipped_and_counted(dataset, work: Path, tmp_path: Path) -> None:
    """No ATTITUDE between 10 s and 14 s: those frames are skipped, never given a stale pose."""

    def keep(m):
        if m.get_type() == "ATTITUDE" and 10.0 < m.time_boot_ms / 1000.0 < 14.0:
            return False
        return True

    gap = work / "gap.tlog"
    rewrite_tlog(work / "flight.tlog", gap, keep)
    rc, s = replay(dataset, tmp_path / "o", telemetry=gap)
    assert rc == 0
    (jump,) = [j for j in s["timestamp_jumps"] if j["stream"] == "attitude"]
    assert jump["kind"] == "gap" and jump["before_s"] <= 10.0 and jump["after_s"] >= 14.0
    t_frames = np.array([int(r.split(",")[1]) * 1e-6 for r in lines_of(dataset.frames)])
    inside = (t_frames >= jump["before_s"]) & (t_frames < jump["after_s"])
    assert s["frames_in_gap"] == int(inside.sum()) >= 40  # every frame between the samples
    assert s["frames_no_pose"] == s["frames_in_gap"]
    assert any("telemetry gaps" in w for w in s["warnings"])
    times = np.array([r["time_s"] for r in read_jsonl(tmp_path / "o" / "steps.jsonl")])
    assert not np.any((times > 10.0 + s["max_pose_gap_s"]) & (times < 14.0 - 0.05))
    # a wider bridge is the user's choice: the frames are then processed
    rc, s2 = replay(dataset, tmp_path / "o2", "--max-pose-gap", "5", telemetry=gap)
    assert rc == 0 and s2["frames_in_gap"] == 0


def test_backward_timestamp_jump_is_reported(dataset, work: Path, tmp_path: Path) -> None:
    """A block of ATTITUDE stamped 5 s in the past (a clock glitch) is dropped and reported."""
    mav = mavutil.mavlink.MAVLink(None, srcSystem=1, srcComponent=1)

    def keep(m):
        t = m.time_boot_ms / 1000.0 if hasattr(m, "time_boot_ms") else None
        if m.get_type() == "ATTITUDE" and t is not None and 20.0 <= t < 21.0:
            m.time_boot_ms -= 5000
            return m.pack(mav)
        return True

    jump = work / "jump.tlog"
    rewrite_tlog(work / "flight.tlog", jump, keep)
    rc, s = replay(dataset, tmp_path / "o", telemetry=jump)
    assert rc == 0
    back = [j for j in s["timestamp_jumps"] if j["kind"] == "backward"]
    assert back and back[0]["stream"] == "attitude"
    assert back[0]["step_s"] == pytest.approx(-5.0, abs=0.3)
    assert s["telemetry_counts"]["attitude_backward"] >= 3
    assert any("timestamp backward" in w for w in s["warnings"])


def test_duplicate_messages_from_two_links_are_not_jumps() -> None:
    keep, jumps, counts = clean_series(np.array([0.0, 0.0, 0.25, 0.25, 0.5]), 0.5, "attitude")
    assert keep.tolist() == [True, False, True, False, True]
    assert jumps == [] and counts["duplicates"] == 2
    keep, jumps, counts = clean_series(np.array([0, 1, 2, 1.5, 1.8, 2.5, 9.0]), 1.0, "a")
    assert keep.tolist() == [True, True, True, False, False, True, True]
    assert [(j.kind, j.before_s, j.after_s) for j in jumps] == [
        ("backward", 2.0, 1.5),
        ("gap", 2.5, 9.0),
    ]
    assert counts["backward"] == 2 and counts["gaps"] == 1
    keep, _, counts = clean_series(np.array([0.0, math.nan, 1.0]), 2.0, "a")
    assert keep.tolist() == [True, False, True] and counts["non_finite"] == 1


# ---------------------------------------------------------------- damaged video / frames
def test_truncated_video_is_processed_up_to_where_it_ends(
    dataset, work: Path, tmp_path: Path
) -> None:
    """A cut AVI (MJPG; its header announces the frame count) is read up to the cut."""
    import cv2

    cap = cv2.VideoCapture(str(work / "camera.mp4"))
    avi = work / "camera.avi"
    writer = cv2.VideoWriter(str(avi), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480))
    for _ in range(150):
        ok, image = cap.read()
        assert ok
        writer.write(image)
    writer.release()
    cap.release()
    data = avi.read_bytes()
    cut = work / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    rc, s = replay(dataset, tmp_path / "o", video=cut)
    assert rc == 0
    assert 80 <= s["frames_read"] < 150 and s["video_frames_announced"] == 150
    assert s["frames_processed"] == s["frames_read"]
    n = s["frames_read"]
    assert any(f"truncated or unreadable after frame {n} of the 150" in w for w in s["warnings"])
    assert any(f"ends at frame {n}" in w for w in s["warnings"])  # before the frames file


def test_truncated_mp4_is_one_clear_error(dataset, work: Path, tmp_path: Path, capsys) -> None:
    """OpenCV's MP4 keeps its index at the end: a cut one cannot be opened, and says so."""
    data = (work / "camera.mp4").read_bytes()
    cut = work / "cut.mp4"
    cut.write_bytes(data[: len(data) // 2])
    rc, _ = replay(dataset, tmp_path / "o", video=cut)
    assert rc == 2
    line = one_line_error(capsys)
    assert str(cut) in line and "OpenCV cannot open" in line


def test_video_longer_than_frames_file(dataset, work: Path, tmp_path: Path) -> None:
    lines = (work / "frames.csv").read_text().splitlines()
    short = work / "short.csv"
    short.write_text("\n".join(lines[:201]) + "\n")
    rc, s = replay(dataset, tmp_path / "o", frames=short)
    assert rc == 0
    assert s["frames_read"] == 200 == s["frames_processed"]
    assert any("longer than the frames file (200 rows)" in w for w in s["warnings"])


def test_video_longer_than_the_log(dataset, work: Path, tmp_path: Path) -> None:
    """An offset that puts the last 10 s of video after the log's end: skipped, counted, said."""
    rc, s = replay(dataset, tmp_path / "o", "--offset", "10")
    assert rc == 0
    assert 90 <= s["frames_after_log"] <= 100  # the last 10 s, less what max_pose_gap_s holds
    assert s["frames_processed"] == s["frames_read"] - s["frames_after_log"]
    assert any("video longer than the log" in w for w in s["warnings"])


def test_video_shorter_than_the_log(dataset, work: Path, tmp_path: Path) -> None:
    """A negative offset: the video covers only the log's middle; every frame has a pose."""
    rc, s = replay(dataset, tmp_path / "o", "--video-start", "5.0", frames=None)
    assert rc == 0
    assert s["frames_processed"] == s["frames_read"] - s["frames_after_log"]
    assert s["first_frame_time_s"] == pytest.approx(5.0)


def test_no_overlap_is_one_clear_error(dataset, tmp_path: Path, capsys) -> None:
    rc, _ = replay(dataset, tmp_path / "o", "--offset", "1000")
    assert rc == 2
    line = one_line_error(capsys)
    assert "no frame was processed" in line and "--offset" in line


def test_frames_file_damage(dataset, work: Path, tmp_path: Path, capsys) -> None:
    lines = (work / "frames.csv").read_text().splitlines()
    truncated = work / "trunc.csv"
    truncated.write_text("\n".join(lines[:101]) + "\n" + lines[101][:3])
    ft = read_frames_csv(truncated)
    assert len(ft) == 100 and "truncated" in ft.warnings[0]
    garbled = work / "garbled.csv"
    garbled.write_text("\n".join([*lines[:50], "x,y", *lines[51:80]]) + "\n")
    ft = read_frames_csv(garbled)
    assert len(ft) == 78 and "line 51" in ft.warnings[0]
    wrong = work / "wrong.csv"
    wrong.write_text("time,frame\n1,2\n")
    rc, _ = replay(dataset, tmp_path / "o", frames=wrong)
    assert rc == 2
    line = one_line_error(capsys)
    assert str(wrong) in line and "seq,time_us" in line


@pytest.mark.parametrize(
    ("args", "needle"),
    [
        (["--video", "/nonexistent/v.mp4"], "file not found"),
        (["--telemetry", "/nonexistent/x.tlog"], "file not found"),
        (["--offset", "nan"], "--offset"),
        (["--fps", "0", "--video-start", "0"], "--fps"),
    ],
)
def test_bad_arguments_are_one_clear_error(
    dataset, tmp_path: Path, capsys, args: list[str], needle: str
) -> None:
    base = {"--video": str(dataset.video), "--telemetry": str(dataset.tlog)}
    extra = []
    it = iter(args)
    for k in it:
        v = next(it)
        if k in base:
            base[k] = v
        else:
            extra += [k, v]
    argv = ["replay", "--out", str(tmp_path), *extra]
    for k, v in base.items():
        argv += [k, v]
    assert main(argv) == 2
    assert needle in one_line_error(capsys)


def test_not_a_video_is_one_clear_error(dataset, tmp_path: Path, capsys) -> None:
    fake = tmp_path / "camera.mp4"
    fake.write_bytes(b"not a video at all" * 100)
    rc, _ = replay(dataset, tmp_path / "o", video=fake)
    assert rc == 2
    assert "OpenCV cannot open" in one_line_error(capsys)


def test_frames_file_beside_the_video_is_the_default(
    dataset, work: Path, tmp_path: Path, capsys
) -> None:
    lines = (work / "frames.csv").read_text().splitlines()
    (work / "frames.csv").write_text("\n".join(lines[:51]) + "\n")  # 50 rows beside the video
    rc, s = replay(dataset, tmp_path / "o", video=work / "camera.mp4", frames=None)
    assert rc == 0 and s["frames_processed"] == 50
    assert s["frame_times"].endswith(str(work / "frames.csv"))
    alone = tmp_path / "alone"
    alone.mkdir()
    (alone / "camera.mp4").write_bytes((work / "camera.mp4").read_bytes())
    rc, _ = replay(dataset, tmp_path / "o2", video=alone / "camera.mp4", frames=None)
    assert rc == 2
    line = one_line_error(capsys)
    assert "no frames.csv beside it" in line and "--video-start" in line


def test_progress_line_only_on_a_terminal() -> None:
    import io

    from companion.replay.run import Progress

    class Tty(io.StringIO):
        def isatty(self) -> bool:
            return True

    tty, pipe = Tty(), io.StringIO()
    for stream in (tty, pipe):
        p = Progress(300, stream)
        p.update(150, 15.0, 6.0, force=True)
        p.close()
    assert "replay: frame 150/300" in tty.getvalue() and "50.0%" in tty.getvalue()
    assert "6.0x real time" in tty.getvalue()
    assert pipe.getvalue() == ""


def test_a_directory_of_images_replays_as_the_video_they_came_from(
    dataset, work: Path, tmp_path: Path, capsys
) -> None:
    """--video DIR: the images in name order, frames.csv inside it by default; the video's own
    frames saved losslessly give the video's steps exactly."""
    import cv2

    rows = lines_of(dataset.frames)[:60]
    frames = tmp_path / "frames60.csv"
    frames.write_text("seq,time_us\n" + "\n".join(rows) + "\n")
    stills = tmp_path / "stills"
    stills.mkdir()
    cap = cv2.VideoCapture(str(dataset.video))
    for i in range(len(rows)):
        ok, image = cap.read()
        assert ok
        cv2.imwrite(str(stills / f"{i:06d}.png"), image)
    cap.release()
    (stills / "frames.csv").write_text(frames.read_text())
    rc, from_video = replay(dataset, tmp_path / "v", frames=frames)
    assert rc == 0
    rc, from_dir = replay(dataset, tmp_path / "d", video=stills, frames=None)
    assert rc == 0 and from_dir["frames_processed"] == from_video["frames_processed"] == 60
    steps = [read_jsonl(out / "steps.jsonl") for out in (tmp_path / "v", tmp_path / "d")]
    est = [
        [(r["time_s"], r["estimate"]["mean_ne"]) for r in s if r.get("kind") == "frame"]
        for s in steps
    ]
    assert est[0] == est[1] and len(est[0]) == 60
    empty = tmp_path / "empty"
    empty.mkdir()
    rc, _ = replay(dataset, tmp_path / "e", video=empty, frames=frames)
    assert rc == 2
    assert "no images" in one_line_error(capsys)
