"""Write the envmap of ``scenes/pt/plugins/envmap.xml``: ``scenes/pt/plugins/envmap_sky.hdr``.

A 32 x 16 latitude-longitude map (row 0 is the zenith, +y in the map's frame): a sky gradient from
a deep blue zenith to a pale horizon, a dim brown ground below the horizon, and a sun blob (a
Gaussian of about 1.5 texels, peak radiance 60) at 40 degrees above the horizon. RGBE (.hdr, 847
bytes): Mitsuba and we both read its quantised texels. The texels are a pure function of this
script. Run ``python -m scenes.make_envmap`` from the repository root.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

OUT = Path(__file__).resolve().parent / "pt" / "plugins" / "envmap_sky.hdr"
W, H = 32, 16


def sky_texels() -> np.ndarray:
    """(H, W, 3) float32 linear RGB."""
    v = (np.arange(H) + 0.5) / H                    # texel centres only set the colours
    u = (np.arange(W) + 0.5) / W
    elev = 0.5 - v                                  # > 0 above the horizon
    t = np.clip(elev / 0.5, 0.0, 1.0)[:, None]
    zenith, horizon, ground = np.array([0.25, 0.45, 1.1]), np.array([1.2, 1.2, 1.1]), np.array([0.18, 0.12, 0.07])
    img = np.where((elev > 0)[:, None, None], (horizon * (1 - t) + zenith * t)[:, None, :],
                   ground[None, None, :]) * np.ones((1, W, 1))
    su, sv = 0.3, 0.5 - 40.0 / 180.0                # the sun: u = 0.3, 40 degrees up
    du = (u[None, :] - su + 0.5) % 1.0 - 0.5
    r2 = (du * W) ** 2 + ((v[:, None] - sv) * H) ** 2
    img = img + (60.0 * np.exp(-r2 / (2 * 1.5 ** 2)))[:, :, None] * np.array([1.0, 0.9, 0.7])
    return img.astype(np.float32)


def write(path: Path = OUT) -> Path:
    """Write the map to ``path`` (RGBE) and return it."""
    import mitsuba as mi
    if not mi.variant():
        mi.set_variant("scalar_rgb")
    mi.Bitmap(sky_texels(), mi.Bitmap.PixelFormat.RGB).write(str(path))
    return path


def main() -> None:
    write()
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes)")


if __name__ == "__main__":
    main()
