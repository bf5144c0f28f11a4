#!/usr/bin/env bash
# Runs the README's "main job" command as written (tests/unit/test_readme.py checks they match).
# The main job is a server: CI waits until it serves a page, checks it, then stops it.
set -euo pipefail
# python's webbrowser honours BROWSER: CI has no one to look at the page.
export BROWSER=true
MAIN_JOB='pip install -e . && forcechains app'
log=$(mktemp)
setsid bash -c "$MAIN_JOB" >"$log" 2>&1 &
pid=$!
trap 'kill -- -"$pid" 2>/dev/null || true' EXIT
python3 - "$pid" "$log" <<'PY'
import os, sys, time, urllib.request
pid, log = int(sys.argv[1]), sys.argv[2]
deadline = time.time() + 1200  # pip install plus building the default ensemble once
while time.time() < deadline:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        sys.exit("main job exited before serving:\n" + open(log).read())
    try:
        urllib.request.urlopen("http://127.0.0.1:5006/liveness", timeout=5)
        page = urllib.request.urlopen("http://127.0.0.1:5006/explorer", timeout=120).read().decode()
        assert "bokeh" in page.lower(), page[:500]
        print("main job: the explorer is served at http://127.0.0.1:5006/explorer")
        sys.exit(0)
    except OSError:
        time.sleep(2)
sys.exit("main job: not serving after 20 minutes:\n" + open(log).read())
PY
tail -n 5 "$log"
