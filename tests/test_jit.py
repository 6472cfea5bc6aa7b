"""transport.jit: the kernel cache directory is keyed by every kernel source module."""
from __future__ import annotations

import shutil

import transport.jit as jit


def _copy_tree(tmp_path, monkeypatch):
    for name in jit.KERNEL_SOURCES:
        (tmp_path / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(jit._ROOT / name, tmp_path / name)
    monkeypatch.setattr(jit, "_ROOT", tmp_path)
    monkeypatch.setattr(jit, "_HERE", tmp_path / "transport")


def test_cache_dir_follows_every_kernel_source(tmp_path, monkeypatch):
    _copy_tree(tmp_path, monkeypatch)
    (tmp_path / "transport" / "unrelated.py").write_text("x = 1\n")
    base = jit.cache_dir()
    assert base.parent == tmp_path / "transport" / "__pycache__"
    assert jit.cache_dir() == base                      # deterministic
    (tmp_path / "transport" / "unrelated.py").write_text("x = 2\n")
    assert jit.cache_dir() == base                      # only kernel sources count
    seen = {base}
    for name in jit.KERNEL_SOURCES:                     # an edit to any one of them moves the cache
        path = tmp_path / name
        original = path.read_bytes()
        path.write_bytes(original + b"\n# edited\n")
        seen.add(jit.cache_dir())
        path.write_bytes(original)
    assert len(seen) == 1 + len(jit.KERNEL_SOURCES)
    assert jit.cache_dir() == base


def test_kernel_sources_find_every_module_that_builds_kernels(tmp_path, monkeypatch):
    _copy_tree(tmp_path, monkeypatch)
    sub = tmp_path / "estimators" / "sub"
    sub.mkdir(parents=True)
    (sub / "weights.py").write_text("from transport.jit import kernel\n")
    (sub / "plain.py").write_text("import numpy\n")
    found = {str(p.relative_to(tmp_path)) for p in jit.kernel_sources()}
    assert found == set(jit.KERNEL_SOURCES) | {"estimators/sub/weights.py"}


def test_kernels_cache_into_the_keyed_directory():
    """Kernels cache into the source-keyed directory, unless the user set NUMBA_CACHE_DIR, which
    wins by design (checked instead of skipped)."""
    import os

    import numba
    user_dir = os.environ.get("NUMBA_CACHE_DIR")
    assert numba.config.CACHE_DIR == (user_dir if user_dir else str(jit.cache_dir()))
