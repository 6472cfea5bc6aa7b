#!/usr/bin/env bash
# Make sure Mitsuba's LLVM variants can run. Usage: ensure_llvm.sh PYTHON
set -u
PY=${1:-python3}
probe() { "$PY" - <<'PYEOF' >/dev/null 2>&1
import mitsuba as mi
mi.set_variant("llvm_ad_rgb")
import drjit as dr
x = dr.llvm.Float([1.0, 2.0]) * 2
dr.eval(x)
PYEOF
}
if probe; then
    echo "[setup] Mitsuba LLVM variants: available"
    exit 0
fi
if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null 2>&1; then
    echo "[setup] Mitsuba LLVM variants need libLLVM >= 16: installing Debian's libllvm19"
    export DEBIAN_FRONTEND=noninteractive
    apt-get install -y -q libllvm19 >/dev/null 2>&1 || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q libllvm19 >/dev/null 2>&1; }
    if probe; then
        echo "[setup] Mitsuba LLVM variants: available (libllvm19 installed)"
        exit 0
    fi
fi
echo "[setup] WARNING: Mitsuba LLVM variants unavailable (no libLLVM >= 16); references fall back to scalar variants (slower)"
exit 0
