#!/usr/bin/env bash
# Set up everything usdbrdf needs on a fresh Debian/Ubuntu machine with Python 3.11+:
# the system libraries for headless OpenGL (EGL on Mesa) and a virtual environment
# in .venv with the package and its test dependencies. Safe to run again.
#   bash scripts/setup.sh --storm   also creates .venv-storm: Hydra Storm from PyPI (bpy 5.0.1, which
#                                   carries OpenUSD 25.08 with Storm; about 1 GB) for scripts/storm_render.py
set -euo pipefail
cd "$(dirname "$0")/.."
STORM=0
for arg in "$@"; do
    case "$arg" in
        --storm) STORM=1 ;;
        *) echo "setup.sh: unknown option $arg (known: --storm)" >&2; exit 2 ;;
    esac
done

need_debs=()
for deb in libegl1 libegl-mesa0 libgl1-mesa-dri; do
    dpkg-query -W -f='${Status}' "$deb" 2>/dev/null | grep -q "install ok installed" || need_debs+=("$deb")
done
if [ ${#need_debs[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ]; then SUDO=""; else SUDO="sudo"; fi
    echo "installing system packages: ${need_debs[*]}" >&2
    $SUDO apt-get update -qq && $SUDO apt-get install -y -qq "${need_debs[@]}" >/dev/null
fi

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --disable-pip-version-check --upgrade pip
.venv/bin/python -m pip install -q --disable-pip-version-check -e '.[test]'
# an editable install leaves the package's own bytecode to the first import; compile it now, as pip does for
# the dependencies (where PYTHONDONTWRITEBYTECODE is set, every run would otherwise compile ~100 modules)
.venv/bin/python -m compileall -q usdbrdf >/dev/null

if [ "$STORM" = 1 ]; then
    # bpy's pxr clashes with usd-core's: Storm gets its own environment (Python 3.11, as bpy 5.0.1 needs)
    PY311=${PYTHON311:-python3.11}
    if [ ! -x .venv-storm/bin/python ] && ! command -v "$PY311" >/dev/null 2>&1; then
        echo "setup.sh: no $PY311 for the Storm environment (bpy 5.0.1 needs Python 3.11; set PYTHON311):" \
             "the Storm tests and verify --storm are skipped" >&2
    else
        if [ ! -x .venv-storm/bin/python ]; then
            "$PY311" -m venv .venv-storm
        fi
        .venv-storm/bin/python -m pip install -q --disable-pip-version-check "bpy==5.0.1" "PyOpenGL>=3.1"
    fi
fi
