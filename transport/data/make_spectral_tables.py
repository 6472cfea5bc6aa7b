"""Generate ``transport/data/spectral_tables.npz``: the spectral tables :mod:`transport.spectra` uses.

Run ``.venv/bin/python transport/data/make_spectral_tables.py`` (needs Mitsuba and, for the
fluorescent illuminants, ``colour-science``: ``pip install colour-science``).

Contents
--------
wavelengths : (95,) float64
    The CIE nodes of Mitsuba 3, 360..830 nm in 5 nm steps.
xyz : (3, 95) float64
    CIE 1931 2-degree colour matching functions exactly as Mitsuba tabulates them
    (``mi.cie1931_xyz`` at the nodes; Mitsuba interpolates them linearly).
d65 : (95,) float64
    CIE D65 as Mitsuba tabulates it, *including* ``MI_CIE_D65_NORMALIZATION``.
fl_wavelengths : (81,) float64
    380..780 nm in 5 nm steps, the nodes of the CIE F-series.
FL1 .. FL12 : (81,) float64
    CIE fluorescent illuminants F1..F12 (relative spectral power, as colour-science ships them).
"""
from pathlib import Path

import numpy as np


def main(out: Path = Path(__file__).with_name("spectral_tables.npz")) -> None:
    import mitsuba as mi
    mi.set_variant("scalar_spectral")
    nodes = np.linspace(360.0, 830.0, 95)
    xyz = np.array([np.array(mi.cie1931_xyz(float(l))) for l in nodes]).T
    d65 = np.array([float(mi.cie_d65(float(l))) for l in nodes])
    tables = dict(wavelengths=nodes, xyz=xyz.astype(np.float64), d65=d65)
    import colour
    fl_nodes = None
    for k in range(1, 13):
        sd = colour.SDS_ILLUMINANTS[f"FL{k}"]
        if fl_nodes is None:
            fl_nodes = np.asarray(sd.wavelengths, np.float64)
        assert np.array_equal(fl_nodes, sd.wavelengths)
        tables[f"FL{k}"] = np.asarray(sd.values, np.float64)
    tables["fl_wavelengths"] = fl_nodes
    np.savez(out, **tables)
    print("wrote", out, {k: v.shape for k, v in tables.items()})


if __name__ == "__main__":
    main()
