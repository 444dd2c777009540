#!/usr/bin/env bash
# End-to-end check that `pip install .` (not editable) gives a working uavnav (not a test: a few minutes).
#
# Builds the wheel offline from this checkout, installs it into a fresh venv that sees the project venv's
# site-packages for the dependencies (torch, numpy, ...: a .pth line; the wheel with --no-deps), and runs,
# from an empty directory outside the checkout:
#   uavnav reproduce smoke --quick --runs R --out O --results F
#   uavnav demo --episodes 2 --out demo.gif --json
# Both must exit 0 and write their outputs; the demo must fly the shipped Layered-RQN (not the planners only).
#
#   scripts/check_install.sh            # uses .venv/bin/python; PYTHON=... to pick another interpreter
#   KEEP=1 scripts/check_install.sh     # keep the temporary folder
set -euo pipefail

HERE="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
PY="${PYTHON:-$HERE/.venv/bin/python}"
TMP="$(mktemp -d "${TMPDIR:-/tmp}/uavnav-install.XXXXXX")"
cleanup() { if [[ -z "${KEEP:-}" ]]; then rm -rf "$TMP"; else echo "kept $TMP"; fi; }
trap cleanup EXIT
export PIP_DISABLE_PIP_VERSION_CHECK=1 PIP_NO_INDEX=1 OMP_NUM_THREADS="${OMP_NUM_THREADS:-1}"

echo "== building the wheel (offline) from $HERE"
mkdir -p "$TMP/src"
# a copy, so the checkout gets no build/ or egg-info; the same folders the sdist would carry
(cd "$HERE" && tar --exclude=.git --exclude=.venv --exclude=./runs --exclude=./build --exclude='*.egg-info' \
     --exclude=__pycache__ --exclude=.pytest_cache --exclude=.ruff_cache --exclude=.hypothesis -cf - .) \
  | tar -xf - -C "$TMP/src"
"$PY" -m pip wheel "$TMP/src" --no-deps --no-build-isolation --no-index -q -w "$TMP/dist"
WHEEL="$(ls "$TMP"/dist/uavnav-*.whl)"
echo "   $(basename "$WHEEL"): $(du -h "$WHEEL" | cut -f1), $("$PY" -c 'import sys, zipfile; n = zipfile.ZipFile(sys.argv[1]).namelist(); print(sum("/_data/configs/" in x for x in n), "config files,", sum("/_data/models/" in x and x.endswith("meta.json") for x in n), "models")' "$WHEEL")"

echo "== installing it into a fresh venv (dependencies from $("$PY" -c 'import sys; print(sys.prefix)'))"
"$PY" -m venv "$TMP/venv"
# the project venv's site-packages, seen by the new venv (--system-site-packages would give the base
# interpreter's, not the project venv's), and placed after the new venv's own so the wheel's uavnav wins
SITE="$("$PY" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
NEW_SITE="$("$TMP/venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "$SITE" > "$NEW_SITE/zz-project-deps.pth"
"$TMP/venv/bin/python" -m pip install --no-deps --no-index -q "$WHEEL"
UAVNAV="$TMP/venv/bin/uavnav"
"$TMP/venv/bin/python" - <<EOF
import uavnav, uavnav.paths as P
assert uavnav.__file__.startswith("$TMP/venv/"), f"uavnav comes from {uavnav.__file__}, not the installed wheel"
assert P.checkout_root() is None, P.checkout_root()
print("   uavnav from", uavnav.__file__, "; data in", P.data_root())
EOF

mkdir -p "$TMP/work"
cd "$TMP/work"
echo "== uavnav reproduce smoke --quick (from $PWD)"
"$UAVNAV" reproduce smoke --quick --workers 1 --runs "$TMP/work/R" --out "$TMP/work/O" --results "$TMP/work/F.md" \
  | tail -n 3
test -s "$TMP/work/F.md" && ls "$TMP/work/O" | grep -q '^smoke' \
  || { echo "FAIL: reproduce smoke wrote no results" >&2; exit 1; }

echo "== uavnav demo --episodes 2"
"$UAVNAV" demo --episodes 2 --out "$TMP/work/demo.gif" --json 2>"$TMP/demo.err" > "$TMP/demo.out" \
  || { cat "$TMP/demo.err" >&2; exit 1; }
grep -v '^{' "$TMP/demo.out" || true
test -s "$TMP/work/demo.gif" || { echo "FAIL: demo wrote no demo.gif" >&2; exit 1; }
tail -n 1 "$TMP/demo.out" | "$PY" -c '
import json, sys
keys = list(json.loads(sys.stdin.read())["results"])
assert any(k.startswith("layered-rqn") for k in keys), f"demo flew the planners only: {keys}"
print("   demo flew:", ", ".join(keys))'
if grep -q "no model at" "$TMP/demo.err"; then echo "FAIL: demo found no shipped model" >&2; exit 1; fi
echo "OK: the installed wheel reproduces smoke and flies the shipped model from $PWD"
