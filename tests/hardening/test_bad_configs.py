"""Bad scenario files and flags over both CLIs: each is one clear line naming the file, key or
value on stderr, exit code 2, no traceback.

Table-driven: a case is (CLI, argv with ``{bad}`` standing for a scenario file written from the
bundled demo with one edit, the edit, a needle the error line must contain). Most cases run the
console-script main in process (fast); the `run` subcommands, which bind sockets and install
signal handlers, run as real processes, including a UDP port that is already in use.
"""

from __future__ import annotations

import socket
import subprocess
import sys
from pathlib import Path

import pytest

from companion.cli import main as companion_main
from flightsim.cli import main as flightsim_main
from tests.sitl.conftest import ROOT

DEMO = (ROOT / "configs" / "scenarios" / "demo.toml").read_text()
MAINS = {"flightsim": flightsim_main, "companion": companion_main}


def _edit(old: str, new: str) -> tuple[str, str]:
    assert old in DEMO, old
    return old, new


# (cli, argv, edit of demo.toml or None, needle)
CASES = [
    ("flightsim", ["check", "{bad}"], ("seed = 7\n", "seed = 7\nspeed_of_light = 3\n"),
     "speed_of_light"),
    ("flightsim", ["check", "{bad}"], _edit("lat_deg = 47.3977", "lat_deg = 95.0"), "lat_deg"),
    ("flightsim", ["check", "{bad}"], _edit("control_dt_s = 1.0", "control_dt_s = -1.0"),
     "control_dt_s"),
    ("flightsim", ["check", "{bad}"], _edit("altitude_m = 150.0", 'altitude_m = "high"'),
     "altitude_m"),
    ("flightsim", ["check", "{bad}"], _edit('mode = "LOITER"', 'mode = "BARREL_ROLL"'),
     "BARREL_ROLL"),
    ("flightsim", ["check", "{bad}"], _edit("hfov_deg = 60.0", "hfov_deg = 400.0"), "hfov_deg"),
    ("flightsim", ["check", "{bad}"], _edit("rate_hz = 10.0", "rate_hz = 0.0"), "rate_hz"),
    ("flightsim", ["check", "{bad}"], _edit('model = "infotrack_uav"', 'model = "no_such_plane"'),
     "no_such_plane"),
    ("flightsim", ["check", "{bad}"],
     _edit("points_m = [[-400.0, 250.0], [0.0, 250.0]]", "points_m = [[-400.0, 250.0]]"),
     "points_m"),
    ("flightsim", ["check", "{bad}"], _edit('motion = "road"', 'motion = "teleport"'), "teleport"),
    ("flightsim", ["check", "{bad}"], _edit("p_miss = 0.1", "p_miss = 1.5"), "p_miss"),
    ("flightsim", ["check", "{bad}"], _edit("north_mps = 0.0", "north_mps = nan"), "north_mps"),
    ("flightsim", ["check", "{bad}"], _edit("[home]", "[home"), "bad.toml"),
    ("flightsim", ["check", "{bad}"], _edit("capture_m = 10.0", "capture_m = -3.0"), "capture_m"),
    ("flightsim", ["check", "no-such-scenario"], None, "no-such-scenario"),
    ("flightsim", ["fly", "{bad}", "--duration", "-5"], None, "--duration"),
    ("flightsim", ["fly", "{bad}", "--pattern", "barrel"], None, "--pattern"),
    ("flightsim", ["fly", "{bad}"], _edit("loiter_radius_m = 100.0", "loiter_radius_m = 1.0"),
     "loiter_radius_m"),
    ("flightsim", ["launch"], None, "launch"),
    ("companion", ["run", "--connect", "udpin:127.0.0.1:1", "--video", "x", "--config", "{bad}"],
     _edit("particles = 1000", "particles = 0"), "particles"),
    ("companion", ["run", "--connect", "udpin:127.0.0.1:1", "--video", "x", "--config", "{bad}"],
     _edit("size_m = [300.0, 300.0]", "size_m = [300.0]"), "size_m"),
    ("companion", ["run", "--connect", "udpin:127.0.0.1:1", "--video", "x", "--config", "{bad}"],
     ("[tracker]\n", "[tracker]\nparticle_count = 5\n"), "particle_count"),
    ("companion", ["run", "--connect", "udpin:127.0.0.1:1", "--video", "x", "--duration", "-1"],
     None, "--duration"),
    ("companion", ["run", "--connect", "udpin:127.0.0.1:1", "--video", "x", "--config",
                   "/nonexistent/scenario.toml"], None, "/nonexistent/scenario.toml"),
    ("companion", ["run", "--video", "x"], None, "--connect"),
    ("companion", ["run", "--connect", "u", "--video", "x", "--autopilot", "inav"], None,
     "--autopilot"),
    ("companion", ["replay", "--video", "/nonexistent/v.mp4", "--telemetry", "/nonexistent/t.tlog"],
     None, "/nonexistent/"),
    ("companion", ["campaign", "/nonexistent/campaign.toml"], None, "/nonexistent/campaign.toml"),
    ("companion", ["experiment", "sim9"], None, "sim9"),
]  # fmt: skip


def _argv(argv: list[str], edit, tmp_path: Path) -> list[str]:
    bad = tmp_path / "bad.toml"
    text = DEMO if edit is None else DEMO.replace(edit[0], edit[1], 1)
    bad.write_text(text)
    return [a.replace("{bad}", str(bad)) for a in argv] + (
        ["--out", str(tmp_path / "o")] if argv[0] in ("fly",) else []
    )


@pytest.mark.parametrize(("cli", "argv", "edit", "needle"), CASES, ids=lambda v: None)
def test_bad_config_or_flag_is_one_line_exit_2(cli, argv, edit, needle, tmp_path, capsys):
    args = _argv(argv, edit, tmp_path)
    try:
        rc = MAINS[cli](args)
    except SystemExit as exc:  # argparse
        rc = exc.code
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith(("INFO", "DEBUG"))]
    assert rc == 2, (args, err)
    assert len(lines) == 1, err
    assert needle in lines[0], (needle, lines[0])
    assert "Traceback" not in err


def _run(cli: str, args: list[str]) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", cli, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
        stdin=subprocess.DEVNULL,
    )


@pytest.mark.parametrize("cli", ["flightsim", "companion"])
def test_udp_port_in_use_is_one_line_exit_2(cli, tmp_path) -> None:
    """Both CLIs, as real processes, asked to listen on a UDP port another socket holds."""
    holder = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    holder.bind(("127.0.0.1", 0))
    port = holder.getsockname()[1]
    url = f"udpin:127.0.0.1:{port}"
    try:
        if cli == "flightsim":
            args = ["run", "demo", "--mavlink", url, "--video-port", "-1", "--duration", "1",
                    "--vehicle", "kinematic", "--out", str(tmp_path / "o")]  # fmt: skip
        else:
            args = ["run", "--connect", url, "--video", "0", "--out", str(tmp_path / "o")]
        out = _run(cli, args)
    finally:
        holder.close()
    lines = [ln for ln in out.stderr.splitlines() if ln.strip() and not ln.startswith("INFO")]
    assert out.returncode == 2, out.stderr
    assert len(lines) == 1 and str(port) in lines[0], out.stderr
    assert "in use" in lines[0].lower(), lines[0]


def test_flightsim_run_bad_flags_are_one_line_exit_2(tmp_path) -> None:
    for args, needle in (
        (["demo", "--speedup", "nan"], "--speedup"),
        (["demo", "--video-port", "70000"], "--video-port"),
        (["demo", "--jpeg-quality", "0"], "--jpeg-quality"),
    ):
        out = _run("flightsim", ["run", *args, "--out", str(tmp_path / "o")])
        lines = out.stderr.strip().splitlines()
        assert out.returncode == 2 and len(lines) == 1 and needle in lines[0], out.stderr
