"""`forcechains bench app --sessions N`: threshold redraws of N - 1 sessions while another switches samples.

All sessions are pages of one headless chromium (separate contexts = separate Panel sessions on
one server), driven concurrently with playwright's asyncio API. Session 1 selects the next sample
(never the others' one) as soon as its previous switch is painted; each other session presses
ArrowRight / ArrowLeft on its threshold slider with the keydown -> painted probe of bench/app.py.
Whatever one session's switch does on the server's event loop shows up in the others' times.
"""
from __future__ import annotations

import asyncio
import statistics
import time

from .app import CHROMIUM, FLAGS, PROBE

WAIT_IDLE = "() => window.Bokeh && Bokeh.documents.length > 0 && Bokeh.documents[0].is_idle"
SELECT_SAMPLE = r"""(k) => {
  const m = [...Bokeh.documents[0].all_models].find(m => m.title == 'Sample (packing)' && m.options !== undefined);
  const opts = m.options.map(o => Array.isArray(o) ? o[0] : o);
  m.value = opts[k % opts.length];
  return opts.length;
}"""
SHOWN = r"""(k) => {
  const fig = [...Bokeh.documents[0].all_models].find(m => m.name == 'packing');
  return fig.title.text.includes(`packing ${k} `);
}"""
N_SAMPLES = r"""() => [...Bokeh.documents[0].all_models].find(m => m.title == 'Sample (packing)' && m.options !== undefined)
  .options.length"""


async def _open(browser, url):
    context = await browser.new_context(viewport={"width": 1320, "height": 900})
    page = await context.new_page()
    await page.goto(url, timeout=300_000)
    await page.wait_for_function(WAIT_IDLE, timeout=300_000)
    return page


async def _switcher(page, stop, out):
    """Select samples 1, 2, ..., n-1, 1, ... (sample 0 is the others'), each as soon as the last is painted."""
    n = await page.evaluate(N_SAMPLES)
    k = 0
    while not stop.is_set():
        k = k % (n - 1) + 1 if n > 1 else 0
        t0 = time.perf_counter()
        await page.evaluate(SELECT_SAMPLE, k)
        await page.wait_for_function(SHOWN, arg=k, timeout=120_000, polling=20)
        await page.evaluate("() => new Promise(r => requestAnimationFrame(() => requestAnimationFrame(r)))")
        out.append(1000 * (time.perf_counter() - t0))
        await asyncio.sleep(0.1)


async def _presser(page, presses, out):
    await page.evaluate(PROBE, ["packing", ["bonds"]])
    await page.locator(".f-slider .noUi-handle").focus()
    for q in range(presses):
        await page.evaluate("window.__m.reset()")
        await page.keyboard.press("ArrowRight" if q % 2 == 0 else "ArrowLeft")
        await page.wait_for_function("n => window.__m.done(n)", arg=1, timeout=120_000, polling=10)
        m = await page.evaluate("window.__m.done(1)")
        out.append((m["data_ms"], m["paint_ms"]))
        await asyncio.sleep(0.25)


def _summary(rows):
    data, paint = [r[0] for r in rows], [r[1] for r in rows]
    return {"n": len(rows), "median_ms": round(statistics.median(paint), 1), "max_ms": round(max(paint), 1),
            "data_median_ms": round(statistics.median(data), 1), "data_max_ms": round(max(data), 1),
            "paint_ms": [round(t, 1) for t in paint], "data_ms": [round(t, 1) for t in data]}


async def run_sessions(server, sessions, presses, backend):
    """Threshold times of sessions 2..N, first with session 1 idle ('quiet'), then while it switches samples.

    Each phase: {'median_ms', 'max_ms' (keydown -> painted), 'data_median_ms', 'data_max_ms'
    (keydown -> data in the browser: what the server's event loop adds), 'n', ...}.
    """
    from playwright.async_api import async_playwright

    url = f"http://127.0.0.1:{server.port}/explorer?backend={backend}"
    async with async_playwright() as p:
        browser = await p.chromium.launch(executable_path=CHROMIUM, headless=True, args=FLAGS)
        pages = [await _open(browser, url) for _ in range(sessions)]  # one after another: no first-load race
        quiet = []
        await asyncio.gather(*(_presser(page, presses, quiet) for page in pages[1:]))
        stop, switches, times = asyncio.Event(), [], []
        switcher = asyncio.create_task(_switcher(pages[0], stop, switches))
        await asyncio.sleep(1.0)  # the first switch is under way
        await asyncio.gather(*(_presser(page, presses, times) for page in pages[1:]))
        stop.set()
        await switcher
        await browser.close()
    return {"sessions": sessions, "presses": presses, "quiet": _summary(quiet), "switching": _summary(times),
            "switches": len(switches), "switch_median_ms": round(statistics.median(switches), 1) if switches else None}
