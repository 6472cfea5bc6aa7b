"""Tests of harness.mitsuba_backend: the LLVM probe, its repair and the scalar fallback.

The real cases run in subprocesses (an old libLLVM aborts the process that renders with it); the
decision logic is also tested with the probe, the library search and apt replaced by stubs.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from harness import mitsuba_backend as B

ROOT = Path(__file__).resolve().parents[1]
OLD_LLVM = Path("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1")  # Debian 12's libllvm15
needs_old_llvm = pytest.mark.skipif(not OLD_LLVM.exists(),
                                    reason=f"{OLD_LLVM} absent (apt-get install libllvm15 to run this)")


@pytest.fixture
def fresh(monkeypatch, tmp_path):
    """No decision made yet in this process tree, and no remembered probe."""
    monkeypatch.setattr(B, "_resolved", None)
    monkeypatch.setattr(B, "_memo_path", lambda: tmp_path / "memo.json")
    for var in (B.ENV_RESOLVED, B.ENV_VARIANT, B.ENV_LIB):
        monkeypatch.delenv(var, raising=False)
    return tmp_path / "memo.json"


def _child_env(**extra) -> dict:
    env = {k: v for k, v in os.environ.items() if k not in (B.ENV_RESOLVED, B.ENV_VARIANT, B.ENV_LIB)}
    env.update(extra)
    return env


@needs_old_llvm
def test01_probe_rejects_old_llvm():
    """LLVM 15 compiles a float multiply but aborts on a real render: the probe says unusable."""
    res = B.probe(str(OLD_LLVM))
    assert not res.ok
    assert res.version is not None and res.version[0] == 15, res
    assert "older than" in res.reason, res.reason


def test02_probe_accepts_a_working_llvm():
    """Every libLLVM >= 16 on this machine that the search would use renders in the probe."""
    libs = B.candidate_libraries()
    if not libs:
        pytest.skip("no libLLVM >= 16 installed (the fallback tests below cover this machine)")
    res = B.probe(libs[0])
    assert res.ok and res.version >= B.MIN_LLVM, res


@needs_old_llvm
def test03_reference_renders_with_old_llvm_forced(tmp_path):
    """DRJIT_LIBLLVM_PATH at LLVM 15: the project's reference path still renders, fixed or scalar.

    Without the probe this exact call dies with SIGABRT inside ``mi.render``.
    """
    code = ("import json, sys; import numpy as np; from harness import references as R; "
            "r = R.render_reference(sys.argv[1], spp=4, passes=2, seed=0, "
            "params={'width': 8, 'height': 8}, cache_dir=sys.argv[2]); "
            "print(json.dumps({'variant': r.mitsuba_variant, 'mean': float(np.mean(r.image))}))")
    proc = subprocess.run([sys.executable, "-c", code, str(ROOT / "scenes/pt/cbox_diffuse.xml"),
                           str(tmp_path)],
                          env=_child_env(DRJIT_LIBLLVM_PATH=str(OLD_LLVM)), cwd=ROOT,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    expected = "llvm_ad_rgb" if B.candidate_libraries() else "scalar_rgb"
    assert out["variant"] == expected, (out, proc.stderr[-500:])
    assert np.isfinite(out["mean"]) and out["mean"] > 0


def test04_fallback_to_scalar_when_nothing_works(fresh, monkeypatch):
    """No usable library and no way to install one: scalar variants, one warning, nothing remembered."""
    probed = []

    def failing_probe(lib, **_):
        probed.append(lib)
        return B.ProbeResult(False, (15, 0, 6), "LLVM 15.0.6 is older than Mitsuba's minimum 16")

    monkeypatch.setattr(B, "probe", failing_probe)
    monkeypatch.setattr(B, "candidate_libraries", lambda: [])
    monkeypatch.setattr(B, "_install_debian_llvm", lambda: "not root with apt-get: cannot install libllvm19")
    with pytest.warns(RuntimeWarning, match="scalar variants"):
        be = B.backend(log=lambda msg: None)
    assert be.kind == "scalar" and be.variant("rgb") == "scalar_rgb"
    assert be.variant("spectral") == "scalar_spectral"
    assert "older than" in be.reason and "cannot install" in be.reason
    assert probed == [None]  # Dr.Jit's own search was the only candidate
    assert not fresh.exists(), "a fallback must be retried next time, not remembered"
    assert json.loads(os.environ[B.ENV_RESOLVED])["kind"] == "scalar"  # child processes follow
    from harness.references import mitsuba_variant
    assert mitsuba_variant("rgb") == "scalar_rgb"
    monkeypatch.setenv(B.ENV_VARIANT, "llvm")
    with pytest.raises(RuntimeError, match="LLVM backend does not work"):
        B.backend()


def test05_repair_by_install_then_remember(fresh, monkeypatch):
    """Old LLVM only, root: libllvm19 is installed, probed, exported and remembered."""
    installed = []
    monkeypatch.setattr(B, "candidate_libraries", lambda: ["/x/libLLVM-19.so"] if installed else [])
    monkeypatch.setattr(B, "_install_debian_llvm", lambda: installed.append(1) or "installed libllvm19")
    monkeypatch.setattr(B, "probe", lambda lib, **_: B.ProbeResult(lib == "/x/libLLVM-19.so", (19, 1, 7), "x"))
    monkeypatch.setattr(B, "_memo_key", lambda: {"libs": ["/x/libLLVM-19.so"]})
    be = B.backend(log=lambda msg: None)
    assert installed and be.kind == "llvm" and be.libllvm == "/x/libLLVM-19.so"
    assert os.environ[B.ENV_LIB] == "/x/libLLVM-19.so"
    assert json.loads(fresh.read_text())["backend"]["libllvm"] == "/x/libLLVM-19.so"
    # The next process reads the memo instead of probing; a changed library set probes again.
    monkeypatch.setattr(B, "probe", lambda lib, **_: pytest.fail("probed despite the memo"))
    assert B._remembered() == be
    monkeypatch.setattr(B, "_memo_key", lambda: {"libs": []})
    assert B._remembered() is None


def test06_user_library_first_then_newest(fresh, monkeypatch):
    """$DRJIT_LIBLLVM_PATH is tried first; when it fails, the newest system library is used."""
    order = []
    monkeypatch.setenv(B.ENV_LIB, "/old/libLLVM-15.so.1")
    monkeypatch.setattr(B, "candidate_libraries", lambda: ["/x/libLLVM-19.so", "/x/libLLVM-17.so"])
    monkeypatch.setattr(B, "probe", lambda lib, **_: order.append(lib) or B.ProbeResult(
        lib == "/x/libLLVM-17.so", (17, 0, 6) if lib else None, "x"))
    messages = []
    be = B.backend(log=messages.append)
    assert order == ["/old/libLLVM-15.so.1", "/x/libLLVM-19.so", "/x/libLLVM-17.so"]
    assert be.libllvm == "/x/libLLVM-17.so" and os.environ[B.ENV_LIB] == "/x/libLLVM-17.so"
    assert len(messages) == 1 and "unusable" in messages[0]


def test07_library_versions_from_file_names():
    assert B._file_version("/usr/lib/x86_64-linux-gnu/libLLVM-19.so") == 19
    assert B._file_version("/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1") == 19
    assert B._file_version("/usr/lib/x86_64-linux-gnu/libLLVM-15.so.1") == 15
    assert B._file_version("/usr/lib/x86_64-linux-gnu/libLLVM-14.0.6.so.1") == 14
    assert B._file_version("/usr/lib/llvm-17/lib/libLLVM.so") == 17
    assert B._file_version("/usr/lib/libfoo.so") is None


def test08_forced_scalar_and_bad_setting(fresh, monkeypatch):
    monkeypatch.setattr(B, "probe", lambda lib, **_: pytest.fail("forced scalar must not probe"))
    monkeypatch.setenv(B.ENV_VARIANT, "scalar")
    assert B.backend().kind == "scalar"
    assert B.ENV_RESOLVED not in os.environ, "a forced choice is not exported as the tree's decision"
    monkeypatch.setenv(B.ENV_VARIANT, "bogus")
    with pytest.raises(ValueError, match="CMIS_MITSUBA_VARIANT='bogus' is not valid"):
        B.backend()


def test09_cli_prints_the_decision():
    """``cmis-bench backend`` (make's set-up, CI) prints the variant in one line."""
    proc = subprocess.run([sys.executable, "-m", "harness.cli", "backend"], cwd=ROOT, env=_child_env(),
                          capture_output=True, text=True, timeout=600)
    line = proc.stdout.strip().splitlines()[-1]
    assert "Mitsuba backend:" in line
    assert (proc.returncode == 0) == ("llvm_ad_rgb" in line), line
