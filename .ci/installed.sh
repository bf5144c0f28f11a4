#!/usr/bin/env bash
# The package installed NON-editable (`pip install .`) in a fresh venv, used from outside the
# checkout: `forcechains app` must serve the explorer from site-packages, and the commands start.
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
python3 -m venv "$tmp/venv"
(cd "$root" && "$tmp/venv/bin/pip" install -q .)
cd "$tmp"  # away from the checkout: only the installed package is importable
"$tmp/venv/bin/python" -c "import forcechains, sys; f = forcechains.__file__; sys.exit(0 if 'site-packages' in f else f'imported {f}, not the installed package')"
"$tmp/venv/bin/forcechains" --help >/dev/null
"$tmp/venv/bin/forcechains" bench app --help >/dev/null
"$tmp/venv/bin/forcechains" app --help >/dev/null
port=${FORCECHAINS_CI_PORT:-5007}
bash "$root/.ci/serve_check.sh" "installed app" "$port" "'$tmp/venv/bin/forcechains' app --no-show --port $port"
echo "installed package: forcechains --help, bench app --help and app work from $tmp/venv"
