"""A headless Chromium on the web view, for the browser test, the view benchmark and the README's
screenshot (selenium and Debian's chromium + chromedriver: the test extra, `make test` installs
the browser).

The browser may reach only the view: every other address goes to a proxy that does not exist, so
a page that needed a CDN would show it (loopback bypasses the proxy).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
CHROMEDRIVER = ("chromedriver",)
NO_NETWORK_PROXY = "http://127.0.0.1:9"  # the discard port: nothing listens there


def find_browser() -> tuple[str, str] | None:
    """(chromium, chromedriver) paths, or None when either is missing."""
    browser = next((p for p in map(shutil.which, CHROMIUM) if p), None)
    driver = next((p for p in map(shutil.which, CHROMEDRIVER) if p), None)
    return (browser, driver) if browser and driver else None


class HeadlessChromium:
    """One headless Chromium session (a fresh profile in a temporary folder); close() ends it."""

    def __init__(self, width: int = 1400, height: int = 900, nice: int = 0) -> None:
        """``nice`` > 0 runs the browser at that lower CPU priority: a stand-in for the
        operator's own computer, where the browser does not compete with the companion."""
        found = find_browser()
        if found is None:
            raise RuntimeError("no chromium + chromedriver on PATH (Debian: chromium-driver)")
        from selenium import webdriver
        from selenium.webdriver.chrome.service import Service

        self.profile = tempfile.mkdtemp(prefix="infotrack-chromium-")
        opts = webdriver.ChromeOptions()
        opts.binary_location = found[0]
        for arg in (
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            "--disable-dev-shm-usage",
            f"--user-data-dir={self.profile}",
            f"--window-size={width},{height}",
            f"--proxy-server={NO_NETWORK_PROXY}",
        ):
            opts.add_argument(arg)
        popen_kw = {"preexec_fn": lambda: os.nice(nice)} if nice > 0 else {}
        service = Service(found[1], popen_kw=popen_kw)
        self.driver: Any = webdriver.Chrome(service=service, options=opts)
        self.driver.set_page_load_timeout(30)

    @property
    def pid(self) -> int:
        """The chromedriver process: the browser's processes all descend from it."""
        return int(self.driver.service.process.pid)

    def open(self, url: str) -> None:
        self.driver.get(url)

    def js(self, script: str) -> Any:
        """The value of a JavaScript expression in the page."""
        return self.driver.execute_script(f"return ({script});")

    def screenshot(self, path: str | Path) -> Path:
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        self.driver.save_screenshot(str(p))
        return p

    def resources(self) -> list[str]:
        """Every URL the page has fetched (the document and its resources)."""
        return list(
            self.js(
                "[location.href].concat(performance.getEntriesByType('resource').map(e => e.name))"
            )
        )

    def close(self) -> None:
        try:
            self.driver.quit()
        finally:
            shutil.rmtree(self.profile, ignore_errors=True)
