#!/usr/bin/env bash
# Runs the README's "main job" command as written (tests/unit/test_readme.py checks they match).
# The main job is a server: CI waits until it serves a page, checks it, then stops it.
set -euo pipefail
MAIN_JOB='pip install -e . && forcechains app'
bash "$(dirname "$0")/serve_check.sh" "main job" 5006 "$MAIN_JOB"
