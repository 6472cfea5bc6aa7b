"""The project's one EXR reader and writer (OpenEXR; no Mitsuba variant needed).

Writes are float32, ZIP-compressed and atomic (a temporary file renamed into place), so a reader
never sees a half-written file. An ``(H, W, 3)`` array is one ``RGB`` channel, ``(H, W)`` one
``Y`` channel, other channel counts ``C0 .. Cn``.
"""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

__all__ = ["write_exr", "read_exr"]


def write_exr(path, arr) -> Path:
    """Write ``arr`` to ``path`` as a float32 EXR, atomically; returns the path."""
    import OpenEXR
    path = Path(path)
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if arr.ndim == 2:
        channels = {"Y": arr}
    elif arr.ndim == 3 and arr.shape[-1] == 3:
        channels = {"RGB": arr}
    elif arr.ndim == 3:
        channels = {f"C{i}": np.ascontiguousarray(arr[..., i]) for i in range(arr.shape[-1])}
    else:
        raise ValueError(f"{path}: an EXR holds (H, W) or (H, W, C) arrays, got shape {arr.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp.exr")
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    try:
        with OpenEXR.File(header, channels) as f:
            f.write(str(tmp))
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)
    return path


def read_exr(path) -> np.ndarray:
    """Read an RGB EXR into an ``(H, W, 3)`` float32 array."""
    import OpenEXR
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"{path}: EXR file not found")
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            arr = ch["RGB"].pixels
        elif "RGBA" in ch:
            arr = ch["RGBA"].pixels[..., :3]
        elif all(c in ch for c in "RGB"):
            arr = np.stack([ch[c].pixels for c in "RGB"], axis=-1)
        else:
            raise ValueError(f"{path}: no RGB channels (found {sorted(ch)})")
    return np.ascontiguousarray(arr, dtype=np.float32)
