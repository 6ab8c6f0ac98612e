"""The files that ship with the package: scenarios, campaigns and the JSBSim aircraft.

In the repository they live in ``configs/`` (the folder you edit); installed, the same folder is
the package ``infotrack.configs`` (``pyproject.toml`` maps one onto the other), so a bundled name
such as ``demo`` resolves from any working directory, in a checkout or from a wheel.
"""

from __future__ import annotations

from importlib import resources
from pathlib import Path


def _configs_dir() -> Path:
    root = resources.files("infotrack.configs")
    # package data of an installed wheel or an editable checkout is a real directory
    return Path(str(root))


CONFIGS_DIR = _configs_dir()
SCENARIOS_DIR = CONFIGS_DIR / "scenarios"
CAMPAIGNS_DIR = CONFIGS_DIR / "campaigns"
AIRCRAFT_DIR = CONFIGS_DIR / "aircraft"


def resolve_bundled(path: str | Path, folder: Path) -> Path:
    """``path`` if it names a file, else the bundled ``folder/<name>.toml`` for a bare name
    (``paper-sim2`` or ``paper-sim2.toml``); otherwise ``path`` unchanged, so the caller's
    file-not-found error names what the user typed."""
    p = Path(path)
    if p.is_file():
        return p
    bundled = folder / (p.name if p.suffix == ".toml" else f"{p.name}.toml")
    if not p.parent.parts and bundled.is_file():
        return bundled
    return p
