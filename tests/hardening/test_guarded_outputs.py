"""Output files on a disk that fills up (a size-limited tmpfs): records are written whole or
not at all, failures are counted and warned about once per interval, writing resumes when
space returns, and the summary lands in the room kept for it."""

from __future__ import annotations

import json
import logging
import subprocess
from pathlib import Path

import pytest

from infotrack.runlog import GuardedFile, GuardedVideo, JsonlWriter, SummaryReserve, lost_writes


@pytest.fixture
def small_disk(tmp_path: Path):
    disk = tmp_path / "disk"
    disk.mkdir()
    cmd = ["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(disk)]
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        pytest.skip(f"cannot mount a size-limited tmpfs here: {exc}")
    if res.returncode != 0:
        print(f"skipped: cannot mount a size-limited tmpfs: {res.stderr.strip()}")
        pytest.skip(f"cannot mount a size-limited tmpfs here: {res.stderr.strip()}")
    yield disk
    subprocess.run(["umount", "-l", str(disk)], capture_output=True, timeout=20)


def _fill(disk: Path) -> Path:
    filler = disk / "filler"
    with filler.open("wb", buffering=0) as fh:
        for chunk in (1 << 16, 1 << 10, 1):
            while True:
                try:
                    fh.write(b"\xff" * chunk)
                except OSError:
                    break
    return filler


def test_jsonl_on_a_full_disk_loses_whole_records_and_resumes(small_disk, caplog) -> None:
    now = [0.0]
    steps = JsonlWriter(small_disk / "steps.jsonl")
    steps.file.clock = lambda: now[0]
    record = {"kind": "frame", "pad": "x" * 3000}
    filler = small_disk / "filler"
    filler.write_bytes(b"\xff" * (600 << 10))  # leaves about 400 kB for the log
    with caplog.at_level(logging.WARNING):
        for _ in range(500):  # about 1.5 MB
            steps.write(record)
            now[0] += 0.1  # 50 s in all
    assert steps.count > 0 and steps.lost > 0 and steps.count + steps.lost == 500
    warned = [r for r in caplog.records if "cannot write" in r.getMessage()]
    assert 1 <= len(warned) <= 1 + 50 // 10  # once per 10 s, not once per record
    assert "No space left on device" in warned[0].getMessage()
    # room again (the filler removed): writing resumes after the last whole record
    written = steps.count
    filler.unlink()
    assert steps.write(record) and steps.count == written + 1
    steps.close()
    lines = (small_disk / "steps.jsonl").read_text().splitlines()
    assert len(lines) == steps.count and all(json.loads(x) == record for x in lines)
    report = lost_writes(steps.file, None)  # None: an output not written (no overlay)
    assert report["lost"] == steps.lost and set(report["files"]) == {"steps.jsonl"}


def test_binary_log_and_video_guard_on_a_full_disk(small_disk) -> None:
    tlog = GuardedFile(small_disk / "companion.tlog")
    assert tlog.write(b"\x00" * 1000)
    filler = _fill(small_disk)
    assert not tlog.write(b"\x01" * 5000)
    assert (small_disk / "companion.tlog").stat().st_size == 1000  # the partial record cut off
    assert tlog.report()["lost"] == 1 and tlog.report()["written"] == 1

    class Writer:
        frames = 0

        def write(self, image) -> None:
            self.frames += 1

        def release(self) -> None:
            pass

    w = Writer()
    video = GuardedVideo(w, small_disk / "overlay.mp4", min_free_bytes=64 << 10)
    assert not video.write(object()) and w.frames == 0  # no room: not handed to the encoder
    filler.unlink()
    assert video.write(object()) and w.frames == 1
    assert video.report() == {"written": 1, "lost": 1, "last_error": "No space left on device"}
    tlog.close()


def test_summary_lands_in_its_reserved_room_or_on_stdout(small_disk, capsys) -> None:
    reserve = SummaryReserve(small_disk, size=64 << 10)
    assert reserve.made
    _fill(small_disk)
    summary = {"command": "companion run", "lost_writes": {"lost": 3}, "pad": "s" * 20000}
    assert reserve.write(small_disk / "summary.json", summary)
    assert json.loads((small_disk / "summary.json").read_text()) == summary
    assert not (small_disk / ".summary-reserve").exists()
    # no room kept and none left: the summary goes to stdout, nothing half-written stays
    (small_disk / "summary.json").unlink()
    _fill(small_disk)
    again = SummaryReserve(small_disk, size=64 << 10)
    assert not again.made
    assert not again.write(small_disk / "summary.json", summary)
    assert not (small_disk / "summary.json").exists()
    assert json.loads(capsys.readouterr().out) == summary
