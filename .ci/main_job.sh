#!/usr/bin/env bash
# Extracted verbatim from the README's "main job" command (tests/unit/test_readme.py checks they match).
set -euo pipefail
pip install -e . && forcechains --help
