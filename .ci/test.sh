#!/usr/bin/env bash
# Extracted verbatim from the README's "test suite" command (tests/unit/test_readme.py checks they match).
set -euo pipefail
pip install -e ".[test]" && pytest
