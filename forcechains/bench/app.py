"""`forcechains bench app`: slider change -> finished browser redraw of the explorer.

In headless Debian chromium via playwright. Builds (once, cached in the user cache dir) an
ensemble of 10,000-grain packings (~23,000 bonds) with five sizes on a 200-point threshold
grid, serves it with `forcechains app` and FORCECHAINS_APP_TIMING=1, and for each backend
presses ArrowRight on (a) the threshold slider of the packing view and (b) the phi slider of the
collapse view. For every press it records, in the page (epoch ms): the keydown, the arrival of
the new data in the figure's sources, the end of the paint that follows, and the server-side
callback time printed by the app. Medians are printed; what dominates is the split
server / transfer+decode / paint. The `sizes` column gives the length of every timed source (the
collapse: its two shared sources, 1 + sizes lines and every point). A second table splits each
press into stages (`breakdown`): from the page's websocket frames (WS_PROBE) and the app's `input`
line (the slider change's whole server processing, start and end), the time until the browser
sends the change, until the server starts on it, the server's work, until the reply's last frame
has arrived, until BokehJS has applied the data, and the paint.

`--sessions N` (N >= 2) measures the app under several users instead: N browser sessions on one
server, session 1 switching samples over and over while the others press ArrowRight/Left on
their threshold slider; it prints the median and max of the others' keydown -> painted times
(a session that waits for another's sample preparation shows it here). `--cache K` keeps only K
samples per file in the server so that switches miss the cache, as on an ensemble of many packings.
"""
from __future__ import annotations

import json
import os
import re
import socket
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path

from .. import _check
from ..errors import InvalidInputError

CHROMIUM = os.environ.get("CHROMIUM", "/usr/bin/chromium")
FLAGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
         "--disable-component-update", "--disable-sync"]

PROBE = r"""([figName, srcNames]) => {
  const doc = Bokeh.documents[0], now = () => performance.timeOrigin + performance.now();
  const models = [...doc.all_models];
  const fig = models.find(m => m.name == figName);
  // a name matches the source of that name and those called name_<digits> (the collapse had one per size
  // before its sizes shared two sources, collapse_lines and collapse_points)
  const named = (s) => srcNames.some(n => s.name == n || new RegExp('^' + n + '_[0-9]+$').test(s.name || ''));
  const srcs = [...new Set(fig.renderers.filter(r => r.data_source && named(r.data_source)).map(r => r.data_source))];
  const M = window.__m = {n_sources: srcs.length};
  M.reset = () => { M.keydown = null; M.data = {}; M.paints = []; };
  M.reset();
  document.addEventListener('keydown', () => { M.keydown = now(); }, true);
  for (const s of srcs) {
    const mark = () => { M.data[s.id] = now(); };
    s.properties.data.change.connect(mark);
    s.patching.connect(mark); s.streaming.connect(mark);
  }
  const pv = Bokeh.index.find_one(fig), paint = pv._actual_paint.bind(pv);
  pv._actual_paint = (...a) => { const r = paint(...a); M.paints.push(now()); return r; };
  M.done = (need) => {
    const ts = Object.values(M.data);
    if (M.keydown == null || ts.length < need) return false;
    const last = Math.max(...ts), p = M.paints.find(t => t >= last);
    if (p == null) return false;
    // websocket frames (WS_PROBE) between the key press and the new data: the first sent, those received
    const ws = window.__ws || {out: [], in: []};
    const out = ws.out.filter(([t]) => t >= M.keydown && t <= last), got = ws.in.filter(([t]) => t >= M.keydown && t <= last);
    return {data_ms: last - M.keydown, paint_ms: p - M.keydown, keydown: M.keydown,
            sent_ms: out.length ? out[0][0] - M.keydown : null, received_ms: got.length ? got[0][0] - M.keydown : null,
            last_received_ms: got.length ? got[got.length - 1][0] - M.keydown : null,
            frames_in: got.length, kb_in: got.reduce((a, [, n]) => a + n, 0) / 1024};
  };
  return {backend: fig.output_backend, sources: srcs.map(s => [s.name, s.get_length()])};
}"""
# Before the page's scripts run: every websocket frame sent and received, with its time (epoch ms) and bytes.
WS_PROBE = r"""(() => {
  const W = window.WebSocket, now = () => performance.timeOrigin + performance.now();
  const log = window.__ws = {out: [], in: []};
  const size = (d) => d.byteLength ?? d.size ?? d.length;
  window.WebSocket = class extends W {
    constructor(...a) { super(...a); this.addEventListener('message', (e) => log.in.push([now(), size(e.data)])); }
    send(d) { log.out.push([now(), size(d)]); return super.send(d); }
  };
})()"""


def bench_ensemble(n_particles, count=4):
    """Path of the cached benchmark ensemble (built on first use with the library)."""
    import numpy as np

    from ..data import build_ensemble, cache_dir

    path = cache_dir() / f"bench_app_n{n_particles}_c{count}.h5"
    if not path.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_suffix(".tmp.h5")
        if tmp.exists():
            tmp.unlink()
        build_ensemble(tmp, sets=({"law": "hertz", "pressure": 1e-3, "polydispersity": 0.2},), n_particles=n_particles,
                       count=count, levels=5, seed=77, f_grid=np.linspace(0.0, 4.0, 200), progress=True)
        os.replace(tmp, path)
    return path


class Server:
    """`forcechains app FILE` in a subprocess with FORCECHAINS_APP_TIMING=1, its timing lines collected."""

    def __init__(self, path, cache=None):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        env = dict(os.environ, FORCECHAINS_APP_TIMING="1", PYTHONUNBUFFERED="1")
        if cache is not None:
            env["FORCECHAINS_APP_CACHE"] = str(cache)
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "forcechains", "app", str(path), "--no-show", "--port", str(self.port)],
            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.timings, self.lines = [], []

        def pump():
            for line in self.proc.stdout:
                self.lines.append(line)
                m = re.match(r"APP_TIMING (\w+) ([\d.]+) ms ([\d.]+)", line)
                if m:
                    self.timings.append((m.group(1), float(m.group(2)), float(m.group(3)) * 1000))
        threading.Thread(target=pump, daemon=True).start()
        deadline = time.monotonic() + 120
        while not self._live():
            if self.proc.poll() is not None or time.monotonic() > deadline:
                self.stop()
                raise RuntimeError("forcechains app did not start:\n" + "".join(self.lines))
            time.sleep(0.2)

    def _live(self):
        try:
            with urllib.request.urlopen(f"http://127.0.0.1:{self.port}/liveness", timeout=2) as r:
                return r.status == 200
        except OSError:
            return False

    def enclosing(self, what, t0, t1, inner):
        """(ms, end epoch ms) of the `what` line in [t0, t1] whose span holds the epoch ms `inner`
        (else the first `what` line there), or None."""
        hits = [(ms, t) for w, ms, t in self.timings if w == what and t0 <= t <= t1]
        holding = [(ms, t) for ms, t in hits if inner is not None and t - ms - 1 <= inner <= t + 1]
        return (holding or hits or [None])[0]

    def stop(self):
        self.proc.terminate()
        try:
            self.proc.wait(10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def run_slider(page, server, handle_css, fig, sources, what, presses):
    meta = page.evaluate(PROBE, [fig, sources])
    need = len(meta["sources"])  # every matching source must have received its new data
    page.locator(f"{handle_css} .noUi-handle").focus()
    rows = []
    for q in range(presses + 1):  # the first press is not timed: it also pays for first-use work in the page
        page.evaluate("window.__m.reset()")
        page.keyboard.press("ArrowRight")
        page.wait_for_function("n => window.__m.done(n)", arg=need, timeout=60_000, polling=10)
        m = page.evaluate(f"window.__m.done({need})")
        page.wait_for_timeout(250)
        if q == 0:
            continue
        k, end = m["keydown"], m["keydown"] + m["paint_ms"]
        cb = [(ms, t) for w, ms, t in server.timings if w == what and k <= t <= end]
        row = {key: m[key] for key in ("data_ms", "paint_ms", "sent_ms", "received_ms", "last_received_ms",
                                       "frames_in", "kb_in")}
        row["server_ms"] = cb[-1][0] if cb else None
        # the slider change's whole server processing: the `input` line around the view's callback (a
        # key press sends value and value_throttled; the second is processed apart, and cheaply)
        hit = server.enclosing("input", k, end, cb[-1][1] if cb else None)
        row["input_ms"], row["input_start_ms"] = (None, None) if hit is None else (hit[0], hit[1] - hit[0] - k)
        row.update(breakdown(row))
        rows.append(row)
    med = {k: round(statistics.median([r[k] for r in rows if r[k] is not None]), 1) for k in rows[0]
           if any(r[k] is not None for r in rows)}
    return {"meta": meta, "median": med, "presses": rows}


STAGES = ("to_send", "to_server", "server", "to_browser", "apply", "paint")


def breakdown(row):
    """One press's keydown -> painted split into stages (ms, None where a mark is missing): the
    browser sends the change, it reaches the server's processing (network and Panel's wait), the
    server processes it (every watcher), the reply's last websocket frame arrives, BokehJS applies
    the new data, and paints."""
    marks = [0.0, row["sent_ms"], row["input_start_ms"], None, row["last_received_ms"], row["data_ms"], row["paint_ms"]]
    if row["input_start_ms"] is not None and row["input_ms"] is not None:
        marks[3] = row["input_start_ms"] + row["input_ms"]
    return {k: None if a is None or b is None else b - a for k, a, b in zip(STAGES, marks, marks[1:])}


def register(topics):
    p = topics.add_parser("app", help="explorer redraw latency in headless chromium", description=__doc__)
    p.add_argument("--presses", type=int, default=9)
    p.add_argument("--n", type=int, default=10000, help="grains per packing")
    p.add_argument("--count", type=int, default=4, help="packings in the benchmark ensemble")
    p.add_argument("--backends", default="canvas,webgl")
    p.add_argument("--sessions", type=int, default=1,
                   help="N >= 2: N concurrent sessions, one switching samples, the others' threshold redraws timed")
    p.add_argument("--file", default=None, help="serve this file instead of the cached benchmark ensemble")
    p.add_argument("--cache", type=int, default=None, help="samples the server keeps per file (default: the app's)")
    p.add_argument("--json-out", default=None)
    p.set_defaults(run=run)


def run(a):
    presses = _check.integer("--presses", a.presses, minimum=1)
    n = _check.integer("--n", a.n, minimum=16)
    count = _check.integer("--count", a.count, minimum=1)
    backends = a.backends.split(",")
    for b in backends:
        _check.choice("--backends", b, ("canvas", "webgl"))
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        raise InvalidInputError("bench app: expected playwright (pip install \"forcechains[test]\"), got none") from None
    if not Path(CHROMIUM).exists():
        raise InvalidInputError(f"bench app: expected chromium at {CHROMIUM} (apt-get install chromium), got none")

    sessions = _check.integer("--sessions", a.sessions, minimum=1)
    cache = None if a.cache is None else _check.integer("--cache", a.cache, minimum=1)
    if a.file is not None and not Path(a.file).is_file():
        raise InvalidInputError(f"--file: expected an existing file, got {a.file!r}")
    path = Path(a.file).resolve() if a.file else bench_ensemble(n, count)
    if sessions >= 2:
        import asyncio

        from .app_sessions import run_sessions

        server = Server(path, cache=cache)
        try:
            result = asyncio.run(run_sessions(server, sessions, presses, backends[0]))
        finally:
            server.stop()
        result.update(file=str(path), cache=cache)
        print(f"file: {path}  sessions: {sessions}  cache: {cache or 'default'}  backend: {backends[0]}")
        print(f"sample switches in session 1: {result['switches']} (median {result['switch_median_ms']} ms to painted)")
        for phase in ("quiet", "switching"):
            r = result[phase]
            print(f"threshold in the other {sessions - 1} sessions, session 1 {phase:9} ({r['n']} presses): "
                  f"painted median {r['median_ms']} ms, max {r['max_ms']} ms; "
                  f"data in browser median {r['data_median_ms']} ms, max {r['data_max_ms']} ms")
        if a.json_out:
            with open(a.json_out, "w") as fh:
                json.dump(result, fh, indent=1)
        return 0
    server = Server(path, cache=cache)
    results = []
    try:
        with sync_playwright() as p:
            browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
            for backend in backends:
                page = browser.new_page(viewport={"width": 1320, "height": 900})
                page.add_init_script(WS_PROBE)
                t0 = time.perf_counter()
                page.goto(f"http://127.0.0.1:{server.port}/explorer?backend={backend}", timeout=300_000)
                page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0 && Bokeh.documents[0].is_idle",
                                       timeout=300_000)
                load_s = time.perf_counter() - t0
                thr = run_slider(page, server, ".f-slider", "packing", ["bonds"], "threshold", presses)
                page.get_by_text("Collapse", exact=True).click()
                page.wait_for_timeout(1000)
                names = ["collapse_points", "collapse_lines"]
                col = run_slider(page, server, ".phi-slider", "collapse", names, "collapse", presses)
                results.append({"backend": backend, "load_s": round(load_s, 2), "threshold": thr, "collapse": col})
                page.close()
            browser.close()
    finally:
        server.stop()
    print(f"ensemble: {path}")
    print(f"{'backend':8} {'view':10} {'sizes':>22} {'server ms':>10} {'data ms':>8} {'painted ms':>10}  (medians of {presses} presses)")
    for r in results:
        for view in ("threshold", "collapse"):
            m = r[view]["median"]
            sizes = ",".join(str(n) for _, n in r[view]["meta"]["sources"])
            print(f"{r['backend']:8} {view:10} {sizes[:22]:>22} {m.get('server_ms', float('nan')):>10} "
                  f"{m['data_ms']:>8} {m['paint_ms']:>10}")
    print(f"\nwhere keydown -> painted goes (medians over the presses, ms): {', '.join(STAGES)}; kB received")
    for r in results:
        for view in ("threshold", "collapse"):
            m = r[view]["median"]
            print(f"{r['backend']:8} {view:10} " + " ".join(f"{m.get(k, float('nan')):>9}" for k in STAGES)
                  + f" {m.get('kb_in', float('nan')):>7}")
    if a.json_out:
        with open(a.json_out, "w") as fh:
            json.dump(results, fh, indent=1)
    return 0
