"""The ``--web`` options of `companion run` and `companion replay`, and the view they open.

The view is off by default and binds 127.0.0.1 unless the user names another address. aiohttp is
the optional extra ``web``: without it, ``--web`` is one clear error.
"""

from __future__ import annotations

import argparse
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from companion.pipeline.config import CompanionConfig
from infotrack.config import UserError

log = logging.getLogger(__name__)


def add_web_arguments(p: argparse.ArgumentParser, *, live: bool) -> None:
    """``--web HOST:PORT``; live (`companion run`) also ``--web-truth FILE`` and ``--web-control``
    (replay has its own ``--truth`` and no aircraft to command)."""
    p.add_argument(
        "--web",
        metavar="HOST:PORT",
        help="serve the live web view (map, video, entropy) here, e.g. 127.0.0.1:8765 "
        "(port 0: any free port; off by default)",
    )
    if not live:
        return
    p.add_argument(
        "--web-truth",
        metavar="FILE",
        help="the simulator's truth.jsonl (in flightsim run --out DIR): the view shows the target",
    )
    p.add_argument(
        "--web-control",
        action="store_true",
        help="add engage / release buttons to the view; each command needs the token printed "
        "at start-up",
    )


def parse_web_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (or ``:PORT`` / ``PORT`` for 127.0.0.1); one clear error otherwise."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise UserError(f"--web {text}: expected HOST:PORT, e.g. 127.0.0.1:8765") from None
    if not 0 <= number <= 65535:
        raise UserError(f"--web {text}: port must be 0-65535")
    return host, number


@dataclass
class OpenView:
    """A running view: its feed (the loop publishes into it), the server and the truth reader."""

    feed: Any
    server: Any
    truth: Any = None

    def close(self) -> None:
        if self.truth is not None:
            self.truth.close()
        self.server.close()

    def summary(self) -> dict[str, Any]:
        out = {"url": self.server.url, **dict(self.feed.counters), **dict(self.server.counters)}
        if self.truth is not None:
            out["truth_records"] = self.truth.records
        return out


def open_web_view(
    args: argparse.Namespace,
    cfg: CompanionConfig,
    engage: Callable[[], None] | None = None,
    release: Callable[[], None] | None = None,
) -> OpenView | None:
    """The view ``args`` asks for (None without ``--web``), started and serving."""
    if not getattr(args, "web", None):
        return None
    host, port = parse_web_address(args.web)
    try:
        from companion.web.feed import ViewFeed
        from companion.web.server import WebControl, WebView
    except ImportError as exc:
        raise UserError(f"--web needs aiohttp: pip install 'infotrack[web]' ({exc})") from None
    from companion.web.truth import TruthFollower

    feed = ViewFeed(cfg.camera, cfg.roads, cfg.planner["dt_s"], cfg.planner["horizon_steps"])
    control = None
    if getattr(args, "web_control", False) and engage is not None and release is not None:
        control = WebControl(engage=engage, release=release)
    try:
        server = WebView(feed, host, port, control=control).start()
    except OSError as exc:
        raise UserError(f"--web {args.web}: cannot serve: {exc.strerror or exc}") from None
    truth_path = getattr(args, "web_truth", None) or getattr(args, "truth", None)
    truth = TruthFollower(truth_path, feed.truth).start() if truth_path else None
    log.info("web view: %s", server.url)
    print(f"companion: web view at {server.url}", flush=True)
    if control is not None:
        print(f"companion: web control token {control.token}", flush=True)
        log.info("web control on: engage / release need the printed token")
    return OpenView(feed, server, truth)
