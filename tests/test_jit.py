"""transport.jit: the kernel cache directory is keyed by every kernel source module."""
from __future__ import annotations

import shutil

import transport.jit as jit


def test_cache_dir_follows_every_kernel_source(tmp_path, monkeypatch):
    for name in jit.KERNEL_SOURCES:
        shutil.copy(jit._HERE / name, tmp_path / name)
    (tmp_path / "unrelated.py").write_text("x = 1\n")
    monkeypatch.setattr(jit, "_HERE", tmp_path)
    base = jit.cache_dir()
    assert base.parent == tmp_path / "__pycache__"
    assert jit.cache_dir() == base                      # deterministic
    (tmp_path / "unrelated.py").write_text("x = 2\n")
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


def test_kernels_cache_into_the_keyed_directory():
    import os

    import numba
    import pytest
    if os.environ.get("NUMBA_CACHE_DIR"):
        pytest.skip("NUMBA_CACHE_DIR is set: the user's directory wins by design")
    assert numba.config.CACHE_DIR == str(jit.cache_dir())
