"""Installed the way users install packages: a wheel, a fresh environment, another folder.

The wheel must carry every package and the bundled files (scenarios, campaigns, the JSBSim
aircraft), so that bundled names resolve from any working directory without a checkout.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
import sysconfig
import tomllib
import venv
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TOP_PACKAGES = ("infotrack", "camera", "flightsim", "companion")


def test_every_package_of_the_tree_is_listed_for_the_wheel():
    listed = set(
        tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"]
    )
    found = {
        ".".join(p.parent.relative_to(ROOT).parts)
        for top in TOP_PACKAGES
        for p in (ROOT / top).rglob("__init__.py")
    }
    assert found | {"infotrack.configs"} == listed


def _run(cmd: list[str], cwd: Path, timeout: float = 300) -> subprocess.CompletedProcess:
    return subprocess.run(
        cmd, cwd=cwd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL
    )


@pytest.fixture(scope="module")
def installed_wheel(tmp_path_factory) -> Path:
    """A fresh virtual environment holding only the built wheel (no editable install); the
    third-party dependencies come from this environment's site-packages as a plain path (its .pth
    files, among them the editable finder of the checkout, are not run)."""
    work = tmp_path_factory.mktemp("wheel")
    src = work / "src"
    tracked = _run(["git", "ls-files", "-z", "--cached", "--others", "--exclude-standard"], ROOT)
    tracked = tracked.stdout.split("\0")
    for rel in filter(None, tracked):  # a copy: building in the checkout would leave build/ there
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    dist = work / "dist"
    built = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(dist),
            str(src),
        ],
        work,
    )
    assert built.returncode == 0, built.stderr[-2000:]
    (wheel,) = dist.glob("infotrack-*.whl")
    env = work / "env"
    venv.EnvBuilder(with_pip=False).create(env)
    py = env / "bin" / "python"
    site = Path(
        _run(
            [str(py), "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"], work
        ).stdout.strip()
    )
    (site / "deps.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    inst = _run(
        [
            sys.executable,
            "-m",
            "pip",
            "--python",
            str(py),
            "install",
            "--no-deps",
            "-q",
            str(wheel),
        ],
        work,
    )
    if "no such option: --python" in inst.stderr:  # pip < 22.3
        inst = _run(
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--no-deps",
                "-q",
                "--target",
                str(site),
                str(wheel),
            ],
            work,
        )
    assert inst.returncode == 0, inst.stderr[-2000:]
    return wheel


def test_the_wheel_holds_the_bundled_files(installed_wheel):
    names = set(zipfile.ZipFile(installed_wheel).namelist())
    for rel in (
        "scenarios/demo.toml",
        "scenarios/paper-sim4.toml",
        "campaigns/smoke.toml",
        "aircraft/infotrack_uav/infotrack_uav.xml",
        "README.md",
    ):
        assert f"infotrack/configs/{rel}" in names
    assert not any(n.startswith(("tests/", "benchmarks/", "configs/")) for n in names)


@pytest.mark.parametrize(
    "args, expect",
    [
        (["flightsim", "check", "demo"], "ok: "),
        (["flightsim", "check", "paper-sim4"], "ok: "),
        (["companion", "campaign", "smoke", "--help"], "usage: companion campaign"),
    ],
)
def test_bundled_names_resolve_from_any_folder(installed_wheel, tmp_path, args, expect):
    env = installed_wheel.parents[1] / "env" / "bin"
    done = _run([str(env / args[0]), *args[1:]], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith(expect)
    if args[1] == "check":  # the scenario came from the installed package, not the checkout
        assert str(ROOT) not in done.stdout
        assert "site-packages/infotrack/configs/scenarios" in done.stdout


def test_the_installed_packages_are_the_wheels(installed_wheel, tmp_path):
    py = installed_wheel.parents[1] / "env" / "bin" / "python"
    code = "import infotrack, camera, flightsim, companion; print(infotrack.__file__)"
    done = _run([str(py), "-c", code], tmp_path)
    assert done.returncode == 0, done.stderr[-2000:]
    assert str(ROOT) not in done.stdout
