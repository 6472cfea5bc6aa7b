"""Which Mitsuba backend renders the references here: LLVM when a libLLVM >= 16 works, else scalar.

Mitsuba's LLVM variants need libLLVM >= 16. Dr.Jit loads whichever ``libLLVM*.so`` it finds first
(or ``$DRJIT_LIBLLVM_PATH``), and an older one compiles trivial kernels but aborts the process
(SIGABRT in instruction selection) on a real render. So a library is only trusted after a probe in a
*subprocess* has read the LLVM version Dr.Jit loaded and rendered a tiny Cornell box in both
``llvm_ad_rgb`` and ``llvm_ad_spectral``; a crash there costs the probe, never the caller.

:func:`backend` resolves the choice once per process tree:

1. ``CMIS_MITSUBA_VARIANT=scalar`` forces the scalar variants (no probe); ``llvm`` demands LLVM.
2. Candidates are probed in order: ``$DRJIT_LIBLLVM_PATH``, Dr.Jit's own search, then every
   ``libLLVM`` >= 16 under the system library folders, newest first.
3. If none works and we are root with ``apt-get``, Debian's ``libllvm19`` is installed and the
   candidates are probed again.
4. Otherwise the references fall back to ``scalar_rgb`` / ``scalar_spectral`` with one warning.

The working library is exported as ``DRJIT_LIBLLVM_PATH`` and the decision as
``CMIS_MITSUBA_BACKEND`` for child processes. Dr.Jit reads that variable when it is *imported*, so
the harness exports a known decision on import (:func:`prepare`) and the CLI and the test suite
decide before they touch Mitsuba; a process that imported Dr.Jit with an old LLVM first is caught
by an in-process version check and renders its references in scalar. A successful probe is also remembered in the
virtual environment (keyed by the library file, Mitsuba and Dr.Jit versions); a fallback is not,
so it is retried next time.

``cmis-bench backend`` (:func:`check`) prints the decision (make's set-up and CI call it); its exit
status is 0 for LLVM and 1 for the scalar fallback.
"""
from __future__ import annotations

import glob
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

__all__ = ["Backend", "backend", "check", "prepare", "probe", "candidate_libraries", "MIN_LLVM"]

MIN_LLVM = (16, 0, 0)
ENV_VARIANT = "CMIS_MITSUBA_VARIANT"
ENV_LIB = "DRJIT_LIBLLVM_PATH"
ENV_RESOLVED = "CMIS_MITSUBA_BACKEND"
DEBIAN_PACKAGE = "libllvm19"
PROBE_TIMEOUT_S = 300
#: benchmarks/bench_reference_backends.py, 128², 64 spp, 2 threads (see the README).
SCALAR_SLOWDOWN = "1.3-1.9x slower per reference"
_LIB_GLOBS = ("/usr/lib/x86_64-linux-gnu/libLLVM*.so*", "/usr/lib/aarch64-linux-gnu/libLLVM*.so*",
              "/usr/lib/llvm-*/lib/libLLVM*.so*", "/usr/lib64/libLLVM*.so*", "/usr/lib/libLLVM*.so*")
_LIB_VERSION = re.compile(r"libLLVM(?:-(\d+)|\.so\.(\d+))")

_resolved: "Backend | None" = None


@dataclass(frozen=True)
class Backend:
    """The Mitsuba backend chosen for references.

    Attributes
    ----------
    kind : {"llvm", "scalar"}
    libllvm : str or None
        The libLLVM Dr.Jit loads (``None``: scalar, or Dr.Jit's own search found a good one).
    llvm_version : str or None
        Version Dr.Jit reported for that library, e.g. ``"19.1.7"``.
    reason : str
        How the choice was made (why scalar, when it is).
    """

    kind: str
    libllvm: str | None = None
    llvm_version: str | None = None
    reason: str = ""

    def variant(self, colour: str) -> str:
        """``llvm_ad_<colour>`` or ``scalar_<colour>``."""
        return f"llvm_ad_{colour}" if self.kind == "llvm" else f"scalar_{colour}"

    def describe(self) -> str:
        if self.kind == "llvm":
            where = self.libllvm or "Dr.Jit's default search"
            return (f"Mitsuba backend: LLVM {self.llvm_version} ({where}); references render in "
                    f"llvm_ad_rgb / llvm_ad_spectral")
        return (f"Mitsuba backend: scalar ({self.reason}); references render in scalar_rgb / "
                f"scalar_spectral ({SCALAR_SLOWDOWN})")


# ------------------------------------------------------------------------------------------------
# The probe (runs in a child process)
# ------------------------------------------------------------------------------------------------

def _probe_child() -> int:
    """Print the loaded LLVM version, then render an 8x8 Cornell box in both LLVM variants."""
    import drjit as dr
    import mitsuba as mi
    import numpy as np

    mi.set_variant("llvm_ad_rgb")
    version = tuple(int(v) for v in dr.detail.llvm_version())
    print(json.dumps({"version": list(version)}), flush=True)
    if version < MIN_LLVM:
        return 0  # rendering would abort the process; the version alone decides
    means = []
    for variant in ("llvm_ad_rgb", "llvm_ad_spectral"):
        mi.set_variant(variant)
        scene = mi.cornell_box()
        scene["sensor"]["film"].update(width=8, height=8, rfilter={"type": "box"})
        img = np.array(mi.render(mi.load_dict(scene), spp=4, seed=1))
        means.append(float(img.mean()))
    print(json.dumps({"version": list(version), "means": means}), flush=True)
    return 0


@dataclass(frozen=True)
class ProbeResult:
    ok: bool
    version: tuple | None
    reason: str


def probe(libllvm: str | None, *, timeout: float = PROBE_TIMEOUT_S) -> ProbeResult:
    """Probe one libLLVM (``None``: Dr.Jit's own search) in a subprocess.

    ``ok`` means Dr.Jit loaded LLVM >= 16 from it and rendered a Cornell box in ``llvm_ad_rgb`` and
    ``llvm_ad_spectral`` with finite, positive means.
    """
    env = {k: v for k, v in os.environ.items() if k not in (ENV_LIB, ENV_RESOLVED)}
    if libllvm is not None:
        env[ENV_LIB] = libllvm
    cmd = [sys.executable, "-c", "import sys, harness.mitsuba_backend as m; sys.exit(m._probe_child())"]
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout,
                              cwd=Path(__file__).resolve().parent.parent)
    except subprocess.TimeoutExpired:
        return ProbeResult(False, None, f"probe timed out after {timeout:.0f} s")
    records = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    version = tuple(records[-1]["version"]) if records else None
    shown = ".".join(map(str, version)) if version else "?"
    if proc.returncode < 0:
        return ProbeResult(False, version, f"LLVM {shown} crashed the probe render "
                           f"({signal.Signals(-proc.returncode).name})")
    if proc.returncode != 0 or not records:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return ProbeResult(False, version, f"probe failed: {last[:200]}")
    if version < MIN_LLVM:
        return ProbeResult(False, version, f"LLVM {shown} is older than Mitsuba's minimum 16")
    means = records[-1].get("means", [])
    if len(means) != 2 or not all(m > 0 and m < float("inf") for m in means):
        return ProbeResult(False, version, f"LLVM {shown} rendered a wrong test image {means}")
    return ProbeResult(True, version, f"LLVM {shown} renders")


# ------------------------------------------------------------------------------------------------
# Candidates, installation, the remembered result
# ------------------------------------------------------------------------------------------------

def _file_version(path: str) -> int | None:
    m = _LIB_VERSION.search(os.path.basename(path))
    if m:
        return int(m.group(1) or m.group(2))
    m = re.search(r"/llvm-(\d+)/", path)
    return int(m.group(1)) if m else None


def candidate_libraries() -> list[str]:
    """System libLLVM files of version >= 16 (by file name), newest first, one per real file."""
    seen, found = set(), []
    for pattern in _LIB_GLOBS:
        for path in glob.glob(pattern):
            real = os.path.realpath(path)
            version = _file_version(path)
            if real in seen or version is None or version < MIN_LLVM[0] or not os.path.isfile(real):
                continue
            seen.add(real)
            found.append((version, path))
    return [path for _, path in sorted(found, key=lambda vp: (-vp[0], vp[1]))]


def _install_debian_llvm() -> str:
    """Install Debian's libllvm19 as root; returns a one-line account of what happened."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0 or shutil.which("apt-get") is None:
        return f"not root with apt-get: cannot install {DEBIAN_PACKAGE}"
    print(f"[cmis] Mitsuba's LLVM variants need libLLVM >= 16: installing Debian's {DEBIAN_PACKAGE}",
          file=sys.stderr, flush=True)
    env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
    install = ["apt-get", "install", "-y", "-q", DEBIAN_PACKAGE]
    run = lambda cmd: subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=900)  # noqa: E731
    try:
        if run(install).returncode != 0:
            run(["apt-get", "update", "-q"])
            if run(install).returncode != 0:
                return f"apt-get install {DEBIAN_PACKAGE} failed"
    except (OSError, subprocess.TimeoutExpired) as e:
        return f"apt-get install {DEBIAN_PACKAGE} failed: {e}"
    return f"installed {DEBIAN_PACKAGE}"


def _memo_path() -> Path:
    return Path(sys.prefix) / ".cmis-mitsuba-backend.json"


def _memo_key() -> dict:
    """What the remembered probe depends on: versions, ``$DRJIT_LIBLLVM_PATH``, every libLLVM file."""
    from importlib.metadata import version
    libs = []
    for path in sorted({p for pattern in _LIB_GLOBS for p in glob.glob(pattern)}):
        try:
            st = os.stat(path)
        except OSError:
            continue
        libs.append([path, st.st_size, int(st.st_mtime)])
    return {"mitsuba": version("mitsuba"), "drjit": version("drjit"),
            "env_lib": os.environ.get(ENV_LIB), "python": sys.executable, "libs": libs}


def _remembered() -> Backend | None:
    try:
        record = json.loads(_memo_path().read_text())
        if record["key"] == _memo_key():
            return Backend(**record["backend"])
    except (OSError, ValueError, KeyError, TypeError):
        pass
    return None


def _remember(be: Backend) -> None:
    try:
        _memo_path().write_text(json.dumps({"key": _memo_key(), "backend": asdict(be)}))
    except OSError:
        pass  # a read-only environment just probes again next time


# ------------------------------------------------------------------------------------------------
# The decision
# ------------------------------------------------------------------------------------------------

def _search(log) -> tuple[Backend | None, list[str]]:
    """Probe ``$DRJIT_LIBLLVM_PATH``, the system's libLLVM >= 16 (newest first), Dr.Jit's search."""
    failures, tried = [], set()
    user_lib = os.environ.get(ENV_LIB) or None
    for lib in [*([user_lib] if user_lib else []), *candidate_libraries(), None]:
        real = os.path.realpath(lib) if lib else None
        if real in tried:
            continue
        tried.add(real)
        res = probe(lib)
        label = lib or "Dr.Jit's default libLLVM"
        if res.ok:
            if user_lib and lib != user_lib:
                log(f"{ENV_LIB}={user_lib} is unusable ({failures[0]}); using {label} instead")
            return Backend("llvm", lib, ".".join(map(str, res.version)), f"{label}: {res.reason}"), failures
        failures.append(f"{label}: {res.reason}")
    return None, failures


def _resolve(log) -> Backend:
    remembered = _remembered()
    if remembered is not None:
        return remembered
    found, failures = _search(log)
    if found is None:
        installed = _install_debian_llvm()
        failures.append(installed)
        if installed.startswith("installed"):
            found, more = _search(log)
            failures += more
    if found is None:
        return Backend("scalar", reason="no working libLLVM >= 16: " + "; ".join(failures))
    _remember(found)
    return found


def _forced() -> str:
    forced = os.environ.get(ENV_VARIANT, "").strip().lower()
    if forced not in ("", "auto", "scalar", "llvm"):
        raise ValueError(f"{ENV_VARIANT}={forced!r} is not valid; valid: 'scalar', 'llvm', 'auto'")
    return forced


def _inherited() -> Backend | None:
    try:
        return Backend(**json.loads(os.environ[ENV_RESOLVED]))
    except (KeyError, ValueError, TypeError):
        return None


def _export(be: Backend) -> None:
    os.environ[ENV_RESOLVED] = json.dumps(asdict(be))
    if be.kind == "llvm" and be.libllvm:
        os.environ[ENV_LIB] = be.libllvm


def _in_process_llvm_ok() -> bool:
    """Dr.Jit reads ``$DRJIT_LIBLLVM_PATH`` when it is imported: if that happened before the decision,
    check the LLVM this process actually loaded (asking its version is safe, rendering is not)."""
    try:
        import drjit as dr
        return tuple(int(v) for v in dr.detail.llvm_version()) >= MIN_LLVM
    except Exception:  # noqa: BLE001 - no LLVM backend in this process
        return False


def prepare() -> None:
    """Export a decision already known (inherited or remembered) before Dr.Jit is imported; no probe.

    ``harness`` calls this when it is imported, so any process that imports the harness before
    Mitsuba loads the right libLLVM.
    """
    try:
        if "drjit" in sys.modules or _forced() == "scalar" or ENV_RESOLVED in os.environ:
            return
    except ValueError:
        return  # reported by backend()
    remembered = _remembered()
    if remembered is not None:
        _export(remembered)


def backend(*, log=None) -> Backend:
    """The backend for references, resolved once per process tree (see the module docstring).

    Raises ``ValueError`` for a malformed ``CMIS_MITSUBA_VARIANT`` and ``RuntimeError`` when it
    says ``llvm`` and no LLVM works.
    """
    global _resolved
    forced = _forced()
    if forced == "scalar":
        return Backend("scalar", reason=f"{ENV_VARIANT}=scalar")
    if _resolved is None:
        if log is None:
            log = lambda msg: print(f"[cmis] {msg}", file=sys.stderr, flush=True)  # noqa: E731
        drjit_loaded = "drjit" in sys.modules
        inherited = _inherited()
        be = inherited or _resolve(log)
        if inherited is None:
            _export(be)
        if be.kind == "llvm" and drjit_loaded and not _in_process_llvm_ok():
            be = Backend("scalar", reason=f"Dr.Jit was imported before the backend was chosen and "
                         f"loaded an LLVM < 16; set {ENV_LIB}={be.libllvm or '<libLLVM >= 16>'}")
            inherited = None
        if be.kind == "scalar" and inherited is None:
            warnings.warn(f"Mitsuba LLVM variants unavailable ({be.reason}): references use the "
                          f"scalar variants ({SCALAR_SLOWDOWN})", RuntimeWarning, stacklevel=2)
        _resolved = be
    if forced == "llvm" and _resolved.kind != "llvm":
        raise RuntimeError(f"{ENV_VARIANT}=llvm but Mitsuba's LLVM backend does not work here "
                           f"({_resolved.reason})")
    return _resolved


def check(prefix: str = "[setup] ") -> int:
    """Decide, print the decision in one line, and return 0 for LLVM, 1 for the scalar fallback and
    2 for a bad ``CMIS_MITSUBA_VARIANT`` (``cmis-bench backend``: make's set-up and CI)."""
    try:
        be = backend(log=lambda msg: print(f"{prefix}{msg}", flush=True))
    except (ValueError, RuntimeError) as e:
        print(f"{prefix}error: {e}", file=sys.stderr)
        return 2
    print(f"{prefix}{be.describe()}", flush=True)
    return 0 if be.kind == "llvm" else 1
