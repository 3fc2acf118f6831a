#!/usr/bin/env bash
# One-shot set-up: system libraries Mitsuba's LLVM backend needs, a virtual environment, the package.
# Safe to re-run; says what it did.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

# Mitsuba's llvm_ad_rgb variant needs libLLVM >= 16 (Debian 12 ships 15, which aborts on fmaximum).
have_llvm=""
for f in /usr/lib/*-linux-gnu/libLLVM-*.so* /usr/lib/*-linux-gnu/libLLVM.so.*; do
    [ -e "$f" ] || continue
    v=$(basename "$f" | sed -E 's/^libLLVM[-.]?(so\.)?([0-9]+).*/\2/')
    case "$v" in ''|*[!0-9]*) continue ;; esac
    if [ "$v" -ge 16 ]; then have_llvm="$f"; fi
done
if [ -n "$have_llvm" ]; then
    echo "setup: libLLVM >= 16 already present ($have_llvm)"
elif [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing libllvm19 (Mitsuba llvm variant) with apt-get"
    apt-get update -qq >/dev/null 2>&1 || true
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null 2>&1 \
        && echo "setup: libllvm19 installed" \
        || echo "setup: could not install libllvm19; Mitsuba will fall back to scalar_rgb (slower)"
else
    echo "setup: no libLLVM >= 16 and not root; Mitsuba will fall back to scalar_rgb (slower)"
fi

# Headless Chromium for the report's browser test (optional: the test skips without it).
if [ "${PRT_SKIP_CHROMIUM:-0}" != "1" ] && ! command -v chromium >/dev/null && [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "setup: installing chromium (report browser test)"
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null 2>&1 \
        && echo "setup: chromium installed" || echo "setup: chromium not installable; the browser test will skip"
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip >/dev/null 2>&1 || true
echo "setup: installing the package and its dependencies into .venv"
.venv/bin/python -m pip install -q -e ".[test]"
touch .venv/.installed
echo "setup: done"
