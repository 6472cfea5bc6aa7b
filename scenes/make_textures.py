"""Write the bitmaps of ``scenes/pt/plugins/bitmap.xml``: ``texture_{a,b,c}.png``.

``texture_a.png``: 8 x 8 sRGB 8-bit texels, a smooth colour ramp with a dark cross (rows 3 and
columns 5 darker) so that a one-texel shift or a v-flip changes the image. ``texture_b.png``:
4 x 4 texels of a coarse two-colour pattern with one bright texel. ``texture_c.png``: 6 wide x 3
high (read with ``raw``: linear), a ramp in u and a step in v. The texels are a pure function
of this script. Run ``python -m scenes.make_textures`` from the repository root.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

DIR = Path(__file__).resolve().parent / "pt" / "plugins"
OUT_A, OUT_B, OUT_C = DIR / "texture_a.png", DIR / "texture_b.png", DIR / "texture_c.png"


def texels_a() -> np.ndarray:
    """(8, 8, 3) uint8 sRGB-encoded."""
    j, i = np.meshgrid(np.arange(8), np.arange(8), indexing="ij")
    img = np.stack([40 + 25 * i, 60 + 20 * j, 200 - 12 * (i + j)], axis=-1).astype(np.float64)
    img[3, :, :] *= 0.35
    img[:, 5, :] *= 0.5
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def texels_b() -> np.ndarray:
    """(4, 4, 3) uint8 sRGB-encoded."""
    img = np.where(((np.arange(4)[:, None] // 2 + np.arange(4)[None, :]) % 2 == 0)[..., None],
                   np.array([220, 180, 60]), np.array([50, 90, 160]))
    img[0, 3] = [255, 255, 255]
    return img.astype(np.uint8)


def texels_c() -> np.ndarray:
    """(3, 6, 3) uint8 (linear with raw)."""
    j, i = np.meshgrid(np.arange(3), np.arange(6), indexing="ij")
    return np.stack([30 + 40 * i, np.where(j == 1, 200, 70) + 0 * i, 150 - 20 * i], axis=-1).astype(np.uint8)


def write(a: Path = OUT_A, b: Path = OUT_B, c: Path = OUT_C) -> tuple[Path, Path, Path]:
    """Write the PNGs and return their paths."""
    import mitsuba as mi
    if not mi.variant():
        mi.set_variant("scalar_rgb")
    for path, texels in ((a, texels_a()), (b, texels_b()), (c, texels_c())):
        mi.Bitmap(texels, mi.Bitmap.PixelFormat.RGB).write(str(path))
    return a, b, c


if __name__ == "__main__":
    for p in write():
        print(f"wrote {p}")
