"""Browser tests of the explorer: Debian's chromium driven by pytest-playwright.

A session fixture builds a tiny test ensemble with the library itself (forcechains.data); a
module fixture serves the explorer through its `panel serve apps/explorer.py` entry point on a
free loopback port (test_bad_input.py serves it with `forcechains app`). Without chromium the
tests skip locally (install it with `apt-get install chromium`); under CI (CI=true) they fail
instead, because .ci/run installs it.
"""
from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CHROMIUM = os.environ.get("CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = Path(os.environ.get("FORCECHAINS_ARTIFACTS", ROOT / "artifacts" / "browser"))
WAIT_IDLE = "() => window.Bokeh && Bokeh.documents.length > 0 && Bokeh.documents[0].is_idle"

# The test ensemble: one parameter set (so `forcechains collapse` fits the same table as the
# app), packings small enough to build in seconds, three sizes by halving.
TEST_SET = ({"law": "hertz", "pressure": 1e-2, "polydispersity": 0.2},)
TEST_RECIPE = {"n_particles": 256, "count": 8, "levels": 3, "seed": 11}


def pytest_collection_modifyitems(config, items):
    for item in items:
        if Path(str(item.fspath)).parent == Path(__file__).parent:
            item.add_marker(pytest.mark.ui)


def _require_chromium():
    if Path(CHROMIUM).exists():
        return
    msg = f"no chromium at {CHROMIUM}: install it with `apt-get install chromium` to run the browser tests"
    if os.environ.get("CI", "").lower() in ("1", "true", "yes"):
        pytest.fail(msg + " (CI=true: browser tests must run, not skip)")
    pytest.skip(msg)


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright hook: launch the system chromium (playwright's download fails offline)."""
    _require_chromium()
    return {**browser_type_launch_args, "executable_path": CHROMIUM, "args": CHROMIUM_FLAGS}


@pytest.fixture(scope="session")
def browser_context_args(browser_context_args):
    return {**browser_context_args, "viewport": {"width": 1320, "height": 900}, "accept_downloads": True}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_http(url, timeout=90.0, proc=None):
    t0 = time.monotonic()
    while True:
        try:
            with urllib.request.urlopen(url, timeout=2) as r:
                if r.status == 200:
                    return
        except OSError:
            pass
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"server exited with code {proc.returncode} before {url} was up")
        if time.monotonic() - t0 > timeout:
            raise TimeoutError(f"{url} not up after {timeout}s")
        time.sleep(0.2)


class Server:
    """A subprocess serving the explorer; keeps its output (the 'terminal') in `log`."""

    def __init__(self, argv, port, path):
        self.port = port
        self.url = f"http://127.0.0.1:{port}/{path}"
        self.log: list[str] = []
        # not cwd=ROOT: `python -m` puts the cwd first on sys.path, and the server must import the
        # installed package (the checkout's only for an editable install), as the tests do
        self.proc = subprocess.Popen(argv, cwd=tempfile.gettempdir(), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                     text=True,
                                     env=dict(os.environ, PYTHONUNBUFFERED="1"))
        threading.Thread(target=lambda: self.log.extend(self.proc.stdout), daemon=True).start()
        wait_http(f"http://127.0.0.1:{port}/liveness", proc=self.proc)

    @property
    def output(self) -> str:
        return "".join(self.log)

    def alive(self) -> bool:
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/liveness", timeout=5) as r:
                return r.status == 200 and self.proc.poll() is None
        except OSError:
            return False

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(15)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)


@pytest.fixture(scope="session")
def ensemble_file(tmp_path_factory):
    """A tiny ensemble built by the library: packings, halved pieces, m2 tables."""
    from forcechains.data import build_ensemble  # an ImportError fails the tests, it does not skip them

    path = tmp_path_factory.mktemp("ensemble") / "test_ensemble.h5"
    build_ensemble(path, sets=TEST_SET, **TEST_RECIPE)
    return path


@pytest.fixture(scope="session")
def percolation_file(tmp_path_factory):
    """Triangular-lattice bond percolation tables (no packings) from the library's CLI."""
    path = tmp_path_factory.mktemp("percolation") / "percolation.h5"
    subprocess.run([sys.executable, "-m", "forcechains", "percolation", "--lattice", "triangular", "--sizes", "8", "12",
                    "16", "24", "--samples", "150", "--seed", "3", "--out", str(path)],
                   cwd=path.parent, check=True, capture_output=True, timeout=300)
    return path


@pytest.fixture(scope="module")
def served(ensemble_file, tmp_path_factory):
    """`panel serve apps/explorer.py --args FILE --data-dir TMP`: the entry point over forcechains.explorer."""
    port = free_port()
    server = Server([sys.executable, "-m", "panel", "serve", str(ROOT / "apps" / "explorer.py"), "--port", str(port),
                     "--address", "127.0.0.1", "--allow-websocket-origin", f"127.0.0.1:{port}", "--liveness",
                     "--args", str(ensemble_file), "--data-dir", str(tmp_path_factory.getbasetemp())], port, "explorer")
    yield server
    server.stop()
    if "Traceback" in server.output:
        print(server.output)


@pytest.fixture
def console(page):
    """Console messages and page errors of the test's page."""
    msgs: list[str] = []
    page.on("console", lambda m: msgs.append(f"{m.type}: {m.text}"))
    page.on("pageerror", lambda e: msgs.append(f"pageerror: {e}"))
    return msgs


def js_errors(msgs):
    return [m for m in msgs if m.startswith(("error", "pageerror")) and not re.search("favicon", m)]


@pytest.fixture(scope="session")
def artifacts():
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS


def goto_app(page, url, timeout=120_000):
    """Load the page and wait until BokehJS reports every view rendered ('document idle')."""
    page.goto(url)
    page.wait_for_function(WAIT_IDLE, timeout=timeout)
