"""`forcechains bench page A.json B.json ... --out docs/benchmarks.md`: the benchmarks page.

Renders the JSON written by `forcechains bench TOPIC --json` (one section per file: the command,
date, machine and version it was measured with, then every table of rows as a Markdown table and
the other values as a list), so the page holds only measured numbers, each with the command that
made it. The page is written under a temporary name and renamed.
"""
from __future__ import annotations

import json
import os

from ..errors import InvalidInputError

INTRO = ("# Benchmarks\n\nRendered by `forcechains bench page JSON... --out FILE.md` from the files written by "
         "`forcechains bench TOPIC --json` (this repository keeps them in docs/bench/). "
         "Speed against error, as measured by `forcechains bench` (the command above "
         "each table; rerun it to measure your machine). Times are medians of repeats, with a "
         "baseline measured in the same process; wall times on a shared machine vary, ratios less.\n")


MAX_TEXT = 300  # characters of a non-table value shown on the page


def _cell(v):
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return ", ".join(_cell(x) for x in v)
    if isinstance(v, dict):
        return "; ".join(f"{k} {_cell(x)}" for k, x in v.items())
    return "—" if v is None else str(v)


def _rows_table(rows):
    cols = []
    for r in rows:
        cols += [k for k in r if k not in cols]
    lines = ["| " + " | ".join(c.replace("|", "/") for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_cell(r.get(c)).replace("|", "/") for c in cols) + " |" for r in rows]
    return lines


def section(name, payload) -> list[str]:
    """The Markdown lines of one bench JSON."""
    meta = payload.get("meta", {})
    lines = [f"## {payload.get('bench', name)}", ""]
    if meta:
        lines += [f"`{meta.get('command', '?')}` — forcechains {meta.get('version', '?')}, {meta.get('date', '?')}, "
                  f"{meta.get('machine', '?')}", ""]
    scalars = []
    for key, value in payload.items():
        if key in ("meta", "bench"):
            continue
        if isinstance(value, list) and value and all(isinstance(r, dict) for r in value):
            lines += [f"**{key}**", ""] + _rows_table(value) + [""]
        else:
            text = _cell(value)
            scalars.append(f"- {key}: {text if len(text) <= MAX_TEXT else text[:MAX_TEXT] + ' … (see the JSON)'}")
    return lines + scalars + [""]


def render(paths) -> str:
    parts = [INTRO]
    for path in paths:
        try:
            with open(path) as fh:
                payload = json.load(fh)
        except (OSError, json.JSONDecodeError) as exc:
            raise InvalidInputError(f"JSON: expected a bench JSON file, got {path!r} ({exc})") from None
        if not isinstance(payload, dict):
            raise InvalidInputError(f"JSON: expected a JSON object from `forcechains bench --json`, got {path!r}")
        parts.append("\n".join(section(os.path.splitext(os.path.basename(path))[0], payload)))
    return "\n".join(parts)


def run(args):
    text = render(args.json)
    tmp = f"{args.out}.tmp{os.getpid()}"
    with open(tmp, "w") as fh:
        fh.write(text)
    os.replace(tmp, args.out)
    print(f"wrote {args.out} ({len(args.json)} benchmarks)")
    return 0


def register(topics):
    p = topics.add_parser("page", help="the benchmarks page (Markdown) from bench JSON files", description=__doc__)
    p.add_argument("json", nargs="+", metavar="JSON", help="files written by forcechains bench TOPIC --json")
    p.add_argument("--out", required=True, metavar="FILE.md", help="the page to write")
    p.set_defaults(run=run)
