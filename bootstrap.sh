#!/usr/bin/env bash
# Set-up on a fresh machine, in one step: the Debian tools the tests use (check_urdf, socat,
# mbpoll), then a virtualenv in .venv with this package and its dev extras. Safe to re-run.
set -euo pipefail
cd "$(dirname "$0")"

APT_PACKAGES=(liburdfdom-tools socat mbpoll)
missing=()
for tool in check_urdf socat mbpoll; do
  command -v "$tool" >/dev/null 2>&1 || missing+=("$tool")
done
if [ ${#missing[@]} -gt 0 ]; then
  sudo=""
  [ "$(id -u)" -eq 0 ] || sudo="sudo"
  echo "bootstrap: installing ${APT_PACKAGES[*]} (missing: ${missing[*]})" >&2
  $sudo apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $sudo apt-get install -y -qq --no-install-recommends "${APT_PACKAGES[@]}" >/dev/null
fi

python3 -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[dev]'
# numba compiles the planner's inner loops when they are first imported and caches them on disk
.venv/bin/python -c 'import planner.kernels'
echo "bootstrap: ready (.venv/bin/twin)" >&2
