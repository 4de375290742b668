#!/usr/bin/env bash
# Set-up for navfuse: system libraries (when root and missing), a venv, the package.
# Idempotent: the Makefile runs it only when pyproject.toml or this file changed.
set -euo pipefail
venv="${1:-.venv}"

# Open3D's pybind module links these; a bare Debian/Ubuntu lacks some of them.
need_libs=(libusb-1.0.so.0 libgomp.so.1 libGL.so.1 libEGL.so.1 libX11.so.6 libudev.so.1)
need_pkgs=(libusb-1.0-0 libgomp1 libgl1 libegl1 libx11-6 libudev1)
missing=()
for i in "${!need_libs[@]}"; do
  if ! ldconfig -p 2>/dev/null | grep -q "${need_libs[$i]}"; then
    missing+=("${need_pkgs[$i]}")
  fi
done
# The browser overlay page's test drives Debian's chromium through chromedriver (selenium).
command -v chromium >/dev/null 2>&1 || missing+=(chromium)
command -v chromedriver >/dev/null 2>&1 || missing+=(chromium-driver)
if [ ${#missing[@]} -gt 0 ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "setup: installing system packages: ${missing[*]}"
    # Another apt (an unattended upgrade, a second checkout's set-up) may hold the lock: wait for it.
    apt-get -o DPkg::Lock::Timeout=600 update -qq >/dev/null
    DEBIAN_FRONTEND=noninteractive apt-get -o DPkg::Lock::Timeout=600 install -y -qq "${missing[@]}" >/dev/null
  else
    echo "setup: warning: missing system packages ${missing[*]} (install them with your package manager; Open3D needs the libraries, the web page's test the browser)" >&2
  fi
fi

py="${PYTHON:-python3}"
"$py" - <<'PYEOF'
import sys
if sys.version_info < (3, 10):
    sys.exit(f"setup: Python >= 3.10 is needed, found {sys.version.split()[0]}")
PYEOF

if [ ! -x "$venv/bin/python" ]; then
  echo "setup: creating $venv"
  "$py" -m venv "$venv"
fi
"$venv/bin/python" -m pip install -q --disable-pip-version-check -e ".[dev,vision,campaign]"
echo "setup: ready ($("$venv/bin/python" --version), $venv)"
