"""Generate the spectral-rendering scenes (application "spectral") and scenes/spectral.toml.

Run ``python -m scenes.make_spectral`` from the repository root. The output is a pure function of this script
and of ``transport/data/spectral_tables.npz`` (the CIE F-series), with fixed number formatting.

Scenes (under ``scenes/spectral/``; every XML declares and uses ``$width``, ``$height``, ``$spp``,
``$max_depth``; box filter, independent sampler, float32 RGB film, ``path`` integrator):

``checker_fl11.xml``
    A Cornell box whose back wall carries a 6×4 ColorChecker-like chart (24 diffuse patches with
    the chart's sRGB colours, upsampled by Jakob–Hanika in spectral mode), lit by a rectangular
    lamp with the CIE F11 tri-band fluorescent spectrum (an ``irregular`` spectrum, used as is by
    Mitsuba). The lamp's spectrum is the parameter ``$light_spd`` (``"λ:value, ..."``), so tests
    can swap in a 1 nm line or a spectrum that is zero over most of the range. max_depth 6.
``glass_dispersion.xml``
    A glass sphere (icosphere with vertex normals) in the Cornell box under a broadband (RGB white,
    i.e. D65) lamp. The glass is ``<bsdf type="$glass_type" id="glass">`` with ``int_ior = $cauchy_a``
    and ``ext_ior = 1``; ``glass_type`` defaults to the stock ``dielectric`` (which our RGB core
    loads), and the Mitsuba reference sets it to the Python ``dispersive`` plugin of
    ``harness/spectral_refs.py``. The Cauchy B (µm²) is ``$cauchy_b__glass`` (η(λ) = A + B/λ²),
    read by ``transport.spectral``. max_depth 10.
``lines_sky.xml``
    A street between two building fronts under a small lamp with two 2 nm emission lines (436,
    589 nm) and a dim RGB sky (constant emitter): the lamp holds ~98 % of the lights' power, the
    sky lights most pixels. Not in the manifest; ``benchmarks/bench_spectral_pdf.py`` measures the
    adaptive wavelength pdf on it.
``chromatic_medium.xml``
    A cube of chromatic homogeneous medium (null boundary; σt = 4·JH(0, 0.02, 1)(λ), i.e. about
    0.07 to 4 per unit across the spectrum, a ~54× spread; albedo 0.8; Henyey–Greenstein g = 0.4)
    on the floor of a Cornell box under a broadband lamp; ``volpath`` with unlimited depth (Russian
    roulette), reference ``volpathmis``. ``$sigma_t_scale`` scales σt.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from scenes import make_scenes as ms

HERE = Path(__file__).resolve().parent
OUT = HERE / "spectral"

# ColorChecker Classic, sRGB 8-bit (BabelColor averages), rows top to bottom.
COLORCHECKER_SRGB8 = [
    (115, 82, 68), (194, 150, 130), (98, 122, 157), (87, 108, 67), (133, 128, 177), (103, 189, 170),
    (214, 126, 44), (80, 91, 166), (193, 90, 99), (94, 60, 108), (157, 188, 64), (224, 163, 46),
    (56, 61, 150), (70, 148, 73), (175, 54, 60), (231, 199, 31), (187, 86, 149), (8, 133, 161),
    (243, 243, 242), (200, 200, 200), (160, 160, 160), (122, 122, 121), (85, 85, 85), (52, 52, 52),
]


def srgb_to_linear(c8) -> np.ndarray:
    c = np.asarray(c8, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def spd_string(wavelengths, values) -> str:
    return ", ".join(f"{ms.fmt(l)}:{ms.fmt(v)}" for l, v in zip(wavelengths, values))


def fl11_spd(target_luminance: float = 12.0) -> str:
    """CIE F11 scaled so that its luminance ``Y_norm ∫ ȳ L`` is ``target_luminance``."""
    from transport.spectra import CIE_Y_NORMALIZATION, cie1931_xyz, cie_fluorescent

    s = cie_fluorescent("FL11")
    grid = np.linspace(360.0, 830.0, 9401)
    Y = CIE_Y_NORMALIZATION * np.trapezoid(s.eval(grid) * cie1931_xyz(grid)[:, 1], grid)
    return spd_string(s.wavelengths, s.values * (target_luminance / Y))


def header(max_depth: int, comment: str, extra_defaults: str = "", integrator: str = "path") -> str:
    """:func:`scenes.make_scenes.header` at 64 × 64 and the Cornell-box camera."""
    return (ms.header(max_depth, comment, "make_spectral.py", 64, extra_defaults, integrator)
            + ms.sensor((0, 0, 3.9), (0, 0, 0)))


# The Cornell box's BSDFs (a grey white) and the black back of the lamps.
BSDFS = ms.cbox_bsdfs((0.6, 0.6, 0.6)) + ms.diffuse("black", (0.0, 0.0, 0.0))

# The dispersive glass (harness/spectral_refs.py) and the chromatic medium, also in make_paper_scenes.
GLASS_DEFAULTS = ('    <default name="glass_type" value="dielectric"/>\n'
                  '    <default name="cauchy_a" value="1.5"/>\n'
                  '    <default name="cauchy_b__glass" value="0.03"/>\n')
GLASS_BSDF = ms.bsdf("$glass_type", ['<float name="int_ior" value="$cauchy_a"/>', '<float name="ext_ior" value="1"/>'],
                     "glass")
MEDIUM_DEFAULTS = '    <default name="sigma_t_scale" value="4"/>\n'
BOUNDARY_BSDF = '\n    <bsdf type="null" id="boundary"/>'


def medium_box(center, half: float) -> str:
    """A cube of the chromatic medium (σt = $sigma_t_scale · rgb (0, 0.02, 1), albedo 0.8, HG g = 0.4)
    with a null boundary."""
    medium = ('        <medium type="homogeneous" name="interior" id="fog">\n'
              '            <rgb name="sigma_t" value="0, 0.02, 1"/>\n'
              '            <float name="scale" value="$sigma_t_scale"/>\n'
              '            <rgb name="albedo" value="0.8, 0.8, 0.8"/>\n'
              '            <phase type="hg">\n                <float name="g" value="0.4"/>\n            </phase>\n'
              '        </medium>')
    return ms.shape("cube", "medium-box", ms.trs_matrix(center, 0.0, (half, half, half)), "boundary",
                    bsdf_inline=medium)


def checker_scene() -> str:
    s = header(6, "ColorChecker-like chart in a Cornell box under a CIE F11 tri-band fluorescent lamp.",
               f'    <default name="light_spd" value="{fl11_spd()}"/>\n')
    s += BSDFS + "".join(ms.diffuse(f"chart{k:02d}", srgb_to_linear(c8)) for k, c8 in enumerate(COLORCHECKER_SRGB8))
    s += "\n" + ms.cbox_walls()
    # 6 x 4 patches on the back wall, 0.26 wide with 0.04 gaps, 2 mm in front of it.
    for k in range(24):
        row, col = divmod(k, 6)
        cx = -0.75 + 0.3 * col
        cy = 0.45 - 0.3 * row + 0.05
        s += ms.rect(f"patch{k:02d}", (cx, cy, -0.998), (0.13, 0, 0), (0, 0.13, 0), f"chart{k:02d}")
    s += ms.cbox_light(0.35, 0.25, '<spectrum name="radiance" value="$light_spd"/>', "black")
    return s + "\n</scene>\n"


def glass_scene() -> str:
    s = header(10, "Dispersive glass sphere (Cauchy A + B/lambda^2) in a Cornell box under a broadband lamp.",
               GLASS_DEFAULTS)
    s += BSDFS + GLASS_BSDF + "\n" + ms.cbox_walls()
    s += ms.shape("obj", "sphere", ms.trs_matrix((0.0, -0.45, 0.1), 0.0, (0.5, 0.5, 0.5)), "glass",
                  filename="meshes/icosphere.obj")
    s += ms.cbox_light(0.12, 0.1, (15, 15, 15), "black")
    return s + "\n</scene>\n"


def medium_scene() -> str:
    s = header(-1, "Chromatic participating medium (sigma_t spans ~50x across the spectrum) in a Cornell box.",
               MEDIUM_DEFAULTS, integrator="volpath")
    s += BSDFS + BOUNDARY_BSDF + "\n" + ms.cbox_walls()
    s += medium_box((0.0, -0.5, 0.0), 0.45)
    s += ms.cbox_light(0.2, 0.15, (15, 15, 15), "black")
    return s + "\n</scene>\n"


def lines_sky_spd(peak: float = 3000.0) -> str:
    """A lamp with two narrow emission lines, 436 and 589 nm (triangles 2 nm either side)."""
    pts = [(360, 0), (434, 0), (436, peak), (438, 0), (587, 0), (589, peak), (591, 0), (830, 0)]
    return spd_string([p[0] for p in pts], [p[1] for p in pts])


def lines_sky_scene() -> str:
    """A street between two building fronts, lit by a small lamp with two narrow lines and a dim
    broad (RGB) sky: the lamp dominates the lights' power, the sky lights most pixels."""
    s = header(6, "Street under a two-line (436/589 nm) lamp and a dim RGB sky.",
               f'    <default name="light_spd" value="{lines_sky_spd()}"/>\n')
    s += ms.diffuse("asphalt", (0.25, 0.25, 0.25)) + ms.diffuse("brick", (0.5, 0.22, 0.15))
    s += ms.diffuse("plaster", (0.7, 0.68, 0.6)) + ms.diffuse("black", (0.0, 0.0, 0.0))
    s += ms.rect("street", (0, -1, -1.5), (1.5, 0, 0), (0, 0, -4.5), "asphalt")
    s += ms.rect("left-front", (-1.2, -0.2, -2), (0, 0, -4), (0, 0.8, 0), "brick")       # faces +x
    s += ms.rect("right-front", (1.2, -0.2, -2), (0, 0, 4), (0, 0.8, 0), "plaster")      # faces -x
    s += ms.rect("lamp", (-0.6, 0.45, -1.0), (0.1, 0, 0), (0, 0, 0.1), "black",          # faces -y
                 '<spectrum name="radiance" value="$light_spd"/>')
    s += f'\n    <emitter type="constant">\n        {ms.rgb("radiance", (0.15, 0.2, 0.3))}\n    </emitter>'
    return s + "\n</scene>\n"


def profiles(quick_resolution: int, quick_reference_spp: int) -> dict:
    return {"quick": dict(resolution=[quick_resolution] * 2, reference_spp=quick_reference_spp, samples=[4, 16],
                          seconds=[0.5, 1.0], seeds=3),
            "paper-full": dict(resolution=[256, 256], reference_spp=16384, samples=[4, 16, 64, 256],
                               seconds=[5.0, 10.0, 20.0, 40.0], seeds=5)}


def manifest() -> str:
    s = ("# Spectral-rendering scenes (application 'spectral'). Generated by "
         "scenes/make_spectral.py.\n# References: Mitsuba llvm_ad_spectral (the dispersive scene with the "
         "Python 'dispersive' BSDF of harness/spectral_refs.py).\n")
    # glass_dispersion.xml's reference needs the Python 'dispersive' BSDF (harness/spectral_refs.py),
    # which the manifest's reference.plugin names.
    entries = [
        ("spectral_checker_fl11", "spectral/checker_fl11.xml", "ColorChecker-like chart under a CIE F11 "
         "tri-band lamp", {"variant": "spectral"}, 32, 2048),
        ("spectral_chromatic_medium", "spectral/chromatic_medium.xml", "chromatic homogeneous medium "
         "(Jakob-Hanika sigma_t from rgb (0, 0.02, 1) x 4: 0.07..4 per unit), HG g = 0.4, null boundary",
         {"variant": "spectral", "integrator": {"type": "volpathmis", "max_depth": -1}}, 32, 2048),
        ("spectral_glass_dispersion", "spectral/glass_dispersion.xml", "dispersive Cauchy glass sphere "
         "under broadband light (reference: Mitsuba with the Python dispersive BSDF)",
         {"variant": "spectral", "plugin": "dispersive"}, 32, 4096),
    ]
    for name, file, comment, ref, qres, qref in entries:
        keys = dict(file=file, application="spectral", reference=ref, params={})
        s += ms.manifest_entry(name, comment, keys, profiles(qres, qref))
    return s


SCENES = {"checker_fl11": checker_scene, "glass_dispersion": glass_scene, "chromatic_medium": medium_scene,
          "lines_sky": lines_sky_scene}     # lines_sky: adaptive p(λ) study (bench_spectral_pdf)


def main() -> None:
    ms.write_scenes(OUT, SCENES, HERE / "spectral.toml", manifest(), icosphere_level=3)
    print("wrote", OUT, "and", HERE / "spectral.toml")


if __name__ == "__main__":
    main()
