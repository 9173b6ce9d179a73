"""Helpers for the live view's tests, its benchmark and its screenshot: a sim daemon and
``gpcd monitor`` as processes, an SSE reader, a headless Chromium (selenium, Debian's
``chromium`` and ``chromium-driver``)."""

from __future__ import annotations

import http.client
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit
from urllib.request import urlopen

import yaml

GPCD = [sys.executable, "-m", "gpcd"]
CHROMIUM = "/usr/bin/chromium"
CHROMEDRIVER = "/usr/bin/chromedriver"
CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
                  "--no-first-run", "--disable-background-networking",
                  "--disable-component-update", "--disable-sync")
"""The machine's network is closed: nothing Chromium would fetch by itself."""


def sim_config(folder: Path, period_s: float = 0.01, **sim: Any) -> Path:
    """A sim daemon's config in ``folder``: runtime, state and telemetry CSV there."""
    path = folder / "gpcd.yaml"
    horizon = max(40, round(0.4 / period_s))
    path.write_text(yaml.safe_dump({
        "controller": {"period_s": period_s, "horizon": horizon},
        "sim": {"initial_tilt_deg": 3.0, **sim},
        "runtime": {"runtime_dir": str(folder / "run"), "state_dir": str(folder / "state"),
                    "telemetry": {"path": str(folder / "telemetry.csv")}},
    }))
    return path


@contextmanager
def daemon(config: Path, duration_s: float | None = None) -> Iterator[subprocess.Popen[str]]:
    """``gpcd start`` on ``config``, running once its control socket answers; stopped (SIGTERM)
    and waited for on the way out."""
    argv = [*GPCD, "start", "--config", str(config)]
    if duration_s is not None:
        argv += ["--duration", str(duration_s)]
    p = subprocess.Popen(argv, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        run = Path(yaml.safe_load(config.read_text())["runtime"]["runtime_dir"])
        deadline = time.monotonic() + 20
        while not (run / "monitor.sock").exists():
            if p.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"the daemon did not start: {p.communicate()[1]}")
            time.sleep(0.02)
        yield p
    finally:
        if p.poll() is None:
            p.terminate()
        p.communicate(timeout=20)


@contextmanager
def monitor(config: Path | None, *extra: str) -> Iterator[str]:
    """``gpcd monitor`` on a free loopback port (on ``config``, else as ``extra`` says: a
    ``--runtime-dir``); yields the page's URL."""
    where = ["--config", str(config)] if config is not None else []
    p = subprocess.Popen([*GPCD, "monitor", *where, "--listen", "127.0.0.1:0", *extra],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert p.stdout is not None
        line = p.stdout.readline()
        if "http://" not in line:
            raise RuntimeError(f"gpcd monitor did not start: {line}{p.communicate()[1]}")
        yield line.split()[3]
    finally:
        p.terminate()
        p.communicate(timeout=10)


CONSUMER = """
import sys, urllib.request
with urllib.request.urlopen(sys.argv[1]) as r:
    while r.read1(65536):
        pass
"""


@contextmanager
def consumer(url: str) -> Iterator[None]:
    """A client reading ``url``'s stream in another process (not this one's interpreter, whose
    loop is being measured)."""
    p = subprocess.Popen([sys.executable, "-c", CONSUMER, url + "api/stream"],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        yield
    finally:
        p.terminate()
        p.wait(10)


def get_json(url: str) -> Any:
    with urlopen(url, timeout=5) as r:
        return json.load(r)


class Sse:
    """A streaming reader of ``url`` (Server-Sent Events): :meth:`rows` yields each event's JSON
    with its arrival on ``time.monotonic_ns``."""

    def __init__(self, url: str, timeout_s: float = 5.0) -> None:
        u = urlsplit(url)
        self.conn = http.client.HTTPConnection(u.hostname or "", u.port, timeout=timeout_s)
        self.conn.request("GET", u.path)
        self.resp = self.conn.getresponse()
        assert self.resp.status == 200, self.resp.status

    def rows(self) -> Iterator[tuple[dict[str, Any], int]]:
        while True:
            line = self.resp.readline()
            if not line:
                return
            if line.startswith(b"data: "):
                yield json.loads(line[6:]), time.monotonic_ns()

    def take(self, n: int) -> list[dict[str, Any]]:
        out = []
        for row, _ in self.rows():
            out.append(row)
            if len(out) == n:
                break
        return out

    def close(self) -> None:
        self.conn.close()


def csv_rows(path: Path) -> dict[int, dict[str, str]]:
    """The telemetry CSV's rows by cycle."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    return {int(v[0]): dict(zip(header, v)) for v in (line.split(",") for line in lines[1:])}


def chromium_present() -> bool:
    return os.access(CHROMIUM, os.X_OK) and os.access(CHROMEDRIVER, os.X_OK) or (
        shutil.which("chromium") is not None and shutil.which("chromedriver") is not None)


@contextmanager
def browser(profile: Path, width: int = 1280, height: int = 900) -> Iterator[Any]:
    """A headless Chromium under selenium, on a fresh profile in ``profile``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    options = webdriver.ChromeOptions()
    options.binary_location = shutil.which("chromium") or CHROMIUM
    for flag in CHROMIUM_FLAGS:
        options.add_argument(flag)
    options.add_argument(f"--user-data-dir={profile}")
    options.add_argument(f"--window-size={width},{height}")
    driver = webdriver.Chrome(service=Service(shutil.which("chromedriver") or CHROMEDRIVER),
                              options=options)
    try:
        yield driver
    finally:
        driver.quit()


def wait_until(predicate: Any, timeout_s: float = 10.0, what: str = "condition") -> Any:
    """Poll ``predicate`` until it returns something true; its value."""
    deadline = time.monotonic() + timeout_s
    while True:
        value = predicate()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        time.sleep(0.05)
