#!/usr/bin/env bash
# The package installed NON-editable (`pip install .`) in a fresh venv, used from outside the
# checkout: `forcechains app` must serve the explorer from site-packages, the commands start, and
# `forcechains reproduce` runs its batch job from the installed package.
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
# the full mode of reproduce runs the batch job from the installed package, on 2 MPI ranks
cat > study.toml <<'SPEC'
seed = 5
[grid]
n_f = 101
[[percolation]]
size = 8
samples = 40
count = 2
[[percolation]]
size = 16
samples = 20
count = 2
SPEC
PATH="$tmp/venv/bin:$PATH" "$tmp/venv/bin/forcechains" reproduce --out study --spec study.toml --ranks 2 --bootstrap 2 --quiet
test -s study/results.json && test -s study.job.h5
port=${FORCECHAINS_CI_PORT:-5007}
bash "$root/.ci/serve_check.sh" "installed app" "$port" "'$tmp/venv/bin/forcechains' app --no-show --port $port"
echo "installed package: forcechains --help, bench app --help, reproduce (full mode, 2 ranks) and app work from $tmp/venv"
