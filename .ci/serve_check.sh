#!/usr/bin/env bash
# Usage: serve_check.sh LABEL PORT COMMAND
# Runs COMMAND (a server) in its own session, waits until it serves the explorer page at
# http://127.0.0.1:PORT/explorer, checks the page, then stops the whole session.
set -euo pipefail
label=$1 port=$2 cmd=$3
# python's webbrowser honours BROWSER: CI has no one to look at the page.
export BROWSER=true
log=$(mktemp)
setsid bash -c "$cmd" >"$log" 2>&1 &
pid=$!
trap 'kill -- -"$pid" 2>/dev/null || true' EXIT
python3 - "$pid" "$log" "$label" "$port" <<'PY'
import os, sys, time, urllib.request
pid, log, label, port = int(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4]
base = f"http://127.0.0.1:{port}"
deadline = time.time() + 1200  # pip install plus building the default ensemble once
while time.time() < deadline:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        sys.exit(f"{label} exited before serving:\n" + open(log).read())
    try:
        urllib.request.urlopen(f"{base}/liveness", timeout=5)
        page = urllib.request.urlopen(f"{base}/explorer", timeout=120).read().decode()
        assert "bokeh" in page.lower(), page[:500]
        print(f"{label}: the explorer is served at {base}/explorer")
        sys.exit(0)
    except OSError:
        time.sleep(2)
sys.exit(f"{label}: not serving after 20 minutes:\n" + open(log).read())
PY
tail -n 5 "$log"
