"""``cmis-bench coverage``: which Mitsuba plugins the RGB path tracer renders at parity, and the
one-line refusal of the others.

Each row changes one plugin of a small base scene (``scenes/pt/plugins/gaussian_default.xml``):
the variant is loaded; a refusal is recorded with its message; a loaded variant is rendered by
``pt`` and by stock Mitsuba (``llvm_ad_rgb``) over independent seeds and compared by
:func:`seed_parity`. Nothing is "supported" without a parity check. The table goes to
``results/coverage.md``.
"""
from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import numpy as np

__all__ = ["seed_parity", "VARIANTS", "coverage_rows", "write_coverage", "cmd_coverage", "add_parser"]

REPO = Path(__file__).resolve().parents[1]
BASE = REPO / "scenes" / "pt" / "plugins" / "gaussian_default.xml"
_BOX = '<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>'
_REFL = '<rgb name="reflectance" value="0.7, 0.5, 0.3"/>'
_LIGHT = '    <shape type="rectangle" id="light">'
_RAD = '<emitter type="area"><rgb name="radiance" value="12, 11, 9"/></emitter>'
_INTEG = '<integrator type="path"><integer name="max_depth" value="6"/></integrator>'
_SKY = REPO / "scenes" / "pt" / "plugins" / "envmap_sky.hdr"     # variants are written elsewhere: absolute
_TEX = REPO / "scenes" / "pt" / "plugins" / "texture_a.png"


def _before_light(xml: str) -> tuple[str, str]:
    return _LIGHT, xml + "\n" + _LIGHT


#: (row label, [(text in the base scene, its replacement), ...]); an empty list is the base scene.
VARIANTS = [
    ("base (gaussian filter, the default)", []),
    ("rfilter box", [("</film>", '<rfilter type="box"/></film>')]),
    ("rfilter tent", [("</film>", '<rfilter type="tent"/></film>')]),
    ("rfilter mitchell", [("</film>", '<rfilter type="mitchell"/></film>')]),
    ("film crop window", [('<integer name="height" value="$height"/>', '<integer name="height" value="$height"/>'
                           '<integer name="crop_offset_x" value="8"/><integer name="crop_offset_y" value="16"/>'
                           '<integer name="crop_width" value="16"/><integer name="crop_height" value="16"/>')]),
    ("integrator direct", [(_INTEG, '<integrator type="direct"/>')]),
    ("path hide_emitters", [(_INTEG, _INTEG.replace("</integrator>", '<boolean name="hide_emitters" '
                                                                     'value="true"/></integrator>'))]),
    ("dielectric", [(_BOX, '<bsdf type="dielectric"/>')]),
    ("conductor Au", [(_BOX, '<bsdf type="conductor"><string name="material" value="Au"/></bsdf>')]),
    ("roughconductor", [(_BOX, '<bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf>')]),
    ("plastic", [(_BOX, '<bsdf type="plastic"/>')]),
    ("roughplastic", [(_BOX, '<bsdf type="roughplastic"/>')]),
    ("roughdielectric", [(_BOX, '<bsdf type="roughdielectric"/>')]),
    ("thindielectric", [(_BOX, '<bsdf type="thindielectric"/>')]),
    ("blendbsdf", [(_BOX, '<bsdf type="blendbsdf"><float name="weight" value="0.3"/><bsdf type="diffuse"/>'
                          '<bsdf type="conductor"/></bsdf>')]),
    ("mask", [(_BOX, '<bsdf type="mask"><float name="opacity" value="0.5"/><bsdf type="diffuse"/></bsdf>')]),
    ("roughdielectric ggx, named IORs, tinted", [(_BOX, '<bsdf type="roughdielectric"><string name="distribution" '
                                                        'value="ggx"/><float name="alpha" value="0.3"/><string '
                                                        'name="int_ior" value="water"/><string name="ext_ior" '
                                                        'value="air"/><rgb name="specular_transmittance" '
                                                        'value="0.8, 0.9, 1.0"/></bsdf>')]),
    ("roughdielectric anisotropic", [(_BOX, '<bsdf type="roughdielectric"><float name="alpha_u" value="0.1"/>'
                                            '<float name="alpha_v" value="0.3"/></bsdf>')]),
    ("twosided blendbsdf", [(_BOX, '<bsdf type="twosided"><bsdf type="blendbsdf"><float name="weight" value="0.5"/>'
                                   '<bsdf type="diffuse"/><bsdf type="roughconductor"><float name="alpha" '
                                   'value="0.2"/></bsdf></bsdf></bsdf>')]),
    ("mask around twosided", [(_BOX, '<bsdf type="mask"><float name="opacity" value="0.3"/><bsdf type="twosided">'
                                     '<bsdf type="diffuse"/></bsdf></bsdf>')]),
    ("blendbsdf in blendbsdf", [(_BOX, '<bsdf type="blendbsdf"><float name="weight" value="0.5"/><bsdf type="diffuse"/>'
                                       '<bsdf type="blendbsdf"><float name="weight" value="0.5"/><bsdf type="diffuse"/>'
                                       '<bsdf type="conductor"/></bsdf></bsdf>')]),
    ("blendbsdf textured weight", [(_BOX, '<bsdf type="blendbsdf"><texture type="checkerboard" name="weight"/>'
                                          '<bsdf type="diffuse"/><bsdf type="conductor"/></bsdf>')]),
    ("principled", [(_BOX, '<bsdf type="principled"/>')]),
    ("bumpmap", [(_BOX, '<bsdf type="bumpmap"><texture type="checkerboard" name="arbitrary"/>'
                        '<bsdf type="diffuse"/></bsdf>')]),
    ("checkerboard reflectance", [(_REFL, '<texture type="checkerboard" name="reflectance"/>')]),
    ("bitmap reflectance (nearest, mirror)", [(_REFL, f'<texture type="bitmap" name="reflectance"><string '
                                                      f'name="filename" value="{_TEX}"/><string name="filter_type" '
                                                      'value="nearest"/><string name="wrap_mode" value="mirror"/>'
                                                      '<transform name="to_uv"><scale value="1.7"/></transform>'
                                                      '</texture>')]),
    ("plastic textured diffuse_reflectance", [(_BOX, '<bsdf type="plastic"><texture type="checkerboard" '
                                                     'name="diffuse_reflectance"/></bsdf>')]),
    ("spectrum wavelength:value reflectance", [(_REFL, '<spectrum name="reflectance" value="400:0.3, 700:0.8"/>')]),
    ("spectrum irregular reflectance", [(_REFL, '<spectrum type="irregular" name="reflectance"><string '
                                                'name="wavelengths" value="400, 700"/><string name="values" '
                                                'value="0.3, 0.8"/></spectrum>')]),
    ("area wavelength:value radiance", [(_RAD, '<emitter type="area"><spectrum name="radiance" '
                                               'value="400:10, 700:12"/></emitter>')]),
    ("area d65 radiance", [(_RAD, '<emitter type="area"><spectrum type="d65" name="radiance"><float name="scale" '
                                  'value="10"/></spectrum></emitter>')]),
    ("area blackbody radiance", [(_RAD, '<emitter type="area"><spectrum type="blackbody" name="radiance">'
                                        '<float name="temperature" value="3000"/></spectrum></emitter>')]),
    ("area checkerboard radiance", [(_RAD, '<emitter type="area"><texture type="checkerboard" '
                                           'name="radiance"/></emitter>')]),
    ("point", [_before_light('<emitter type="point"><point name="position" x="1" y="2" z="1"/>'
                             '<rgb name="intensity" value="3"/></emitter>')]),
    ("constant", [_before_light('<emitter type="constant"><rgb name="radiance" value="0.2"/></emitter>')]),
    ("spot (the only light)", [(_RAD, ""), _before_light(
        '<emitter type="spot"><transform name="to_world"><lookat origin="1, 3, 1.5" target="0, 0.4, 0" '
        'up="0, 1, 0"/></transform><float name="cutoff_angle" value="30"/><rgb name="intensity" value="30"/>'
        '</emitter>')]),
    ("spot with a texture", [_before_light('<emitter type="spot"><texture type="checkerboard" name="texture"/>'
                                           '</emitter>')]),
    ("directional (the only light)", [(_RAD, ""), _before_light(
        '<emitter type="directional"><vector name="direction" value="0.3, -1, -0.4"/><rgb name="irradiance" '
        'value="3"/></emitter>')]),
    ("envmap (the only light)", [(_RAD, ""), _before_light(
        f'<emitter type="envmap" id="sky"><string name="filename" value="{_SKY}"/><float name="scale" value="0.5"/>'
        '<transform name="to_world"><rotate y="1" angle="-70"/></transform></emitter>')]),
    ("envmap beside the area light", [_before_light(
        f'<emitter type="envmap"><string name="filename" value="{_SKY}"/><float name="scale" value="0.3"/></emitter>')]),
    ("envmap with a scaling to_world", [_before_light(
        f'<emitter type="envmap" id="sky"><string name="filename" value="{_SKY}"/><transform name="to_world">'
        '<scale value="2"/></transform></emitter>')]),
    ("sphere", [('<shape type="cube" id="box">', '<shape type="sphere" id="box">')]),
    ("disk", [('<shape type="rectangle" id="light">', '<shape type="disk" id="light">')]),
    ("cylinder", [('<shape type="cube" id="box">', '<shape type="cylinder" id="box">')]),
    ("instance of a shapegroup", [_before_light(
        '<shape type="shapegroup" id="g"><shape type="cube"><transform name="to_world"><scale value="0.3"/>'
        '</transform></shape></shape><shape type="instance"><ref id="g"/><transform name="to_world"><scale '
        'x="1.5" y="1" z="1"/><rotate y="1" angle="20"/><translate x="1.1" y="0.31" z="0.6"/></transform></shape>')]),
    ("thinlens sensor", [('<sensor type="perspective">', '<sensor type="thinlens"><float name="aperture_radius" '
                                                         'value="0.05"/><float name="focus_distance" value="5"/>')]),
    ("volpath + homogeneous medium", [(_INTEG, '<integrator type="volpath"/>'),
                                      ('<shape type="cube" id="box">', '<shape type="cube" id="box"><medium '
                                       'type="homogeneous" name="interior"><float name="sigma_t" value="1.5"/>'
                                       '</medium>'),
                                      (_BOX, '<bsdf type="null"/>')]),
]


def seed_parity(ours, ref, *, block=8, alpha_global=1e-3, alpha_blocks=1e-2):
    """``(passed, summary)``: Welch t-tests of per-seed image means (per channel) and of per-seed
    ``block × block`` means (per block and channel) of ``ours`` against ``ref`` (both
    ``(seeds, H, W, 3)`` of independent renders), Šidák-corrected. Seeds, not pixels, are the
    samples, so correlated pixels (reconstruction filters, path reuse) are fine."""
    from scipy import stats as sps

    from .stats import sidak_level

    def means(x):
        n, H, W, C = x.shape
        return x.reshape(n, -1, C).mean(1), x.reshape(n, H // block, block, W // block, block, C).mean((2, 4))
    (go, bo), (gr, br) = means(np.asarray(ours, np.float64)), means(np.asarray(ref, np.float64))
    pg = sps.ttest_ind(go, gr, axis=0, equal_var=False).pvalue
    pb = sps.ttest_ind(bo, br, axis=0, equal_var=False).pvalue
    pg = np.where(np.isnan(pg), 1.0, pg)       # black on both sides
    pb = np.where(np.isnan(pb), 1.0, pb)
    ok_g = bool(np.all(pg >= sidak_level(alpha_global, pg.size)))
    ok_b = bool(np.all(pb >= sidak_level(alpha_blocks, pb.size)))
    ratio = go.mean(0) / np.where(gr.mean(0) != 0, gr.mean(0), 1.0)
    return ok_g and ok_b, f"mean ratio {np.round(ratio, 4)}, min p global {pg.min():.2e}, blocks {pb.min():.2e}"


def _render_pair(path: Path, seeds: int, spp: int):
    from baselines.pt import PathTracer
    from transport import Budget
    from transport.scene import load_scene

    from .references import _MitsubaSession
    scene = load_scene(path)
    ours = np.stack([PathTracer(samples_per_pass=spp).render(scene, Budget(samples=spp), seed=100 + k).image
                     for k in range(seeds)])
    with _MitsubaSession(path, variant="rgb", integrator=None, params=None, threads=None) as s:
        s.warm_up()
        ref = np.stack([s.render_pass(4 * spp, 7, k)[0] for k in range(seeds)])
    return ours, ref


def coverage_rows(variants=VARIANTS, *, seeds: int = 8, spp: int = 64, progress=None):
    """One dict per variant: ``plugin``, ``status`` (``parity``, ``MISMATCH``, ``refused``),
    ``ratio`` (ours/Mitsuba per channel), ``detail`` (the refusal line or the test summary)."""
    from transport.scene import load_scene
    base = BASE.read_text()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, edits) in enumerate(variants):
            text = base
            for old, new in edits:
                if old not in text:
                    raise ValueError(f"coverage variant {label!r}: {old!r} is not in {BASE.name}")
                text = text.replace(old, new, 1)
            path = Path(tmp) / f"v{i:02d}.xml"
            path.write_text(text)
            if progress:
                progress(label)
            try:
                load_scene(path)
                ours, ref = _render_pair(path, seeds, spp)
            except Exception as e:  # noqa: BLE001 - a refusal is a row
                rows.append({"plugin": label, "status": "refused", "ratio": None,
                             "detail": str(e).replace(str(path), f"<{path.name}>").splitlines()[0]})
                continue
            ok, summary = seed_parity(ours, ref)
            m_o, m_r = ours.reshape(seeds, -1, 3).mean(1), ref.reshape(seeds, -1, 3).mean(1)
            se = np.sqrt(m_o.var(0, ddof=1) / seeds + m_r.var(0, ddof=1) / seeds) / np.maximum(m_r.mean(0), 1e-300)
            rows.append({"plugin": label, "status": "parity" if ok else "MISMATCH",
                         "ratio": [f"{r:.4f} ± {s:.4f}" for r, s in zip(m_o.mean(0) / m_r.mean(0), se)],
                         "detail": summary})
    return rows


def write_coverage(rows, out: Path, *, seeds: int, spp: int) -> None:
    lines = ["# Mitsuba plugin coverage of `pt`", "",
             f"One plugin changed per row in `{BASE.relative_to(REPO)}`; `pt` at {seeds} seeds × {spp} spp against "
             f"Mitsuba llvm_ad_rgb at {seeds} seeds × {4 * spp} spp (seed t-tests of the image mean and 8×8 "
             "blocks, `harness.coverage.seed_parity`). Written by `cmis-bench coverage`.", "",
             "| plugin | supported? | ratio ours/Mitsuba (R, G, B) ± se | error line when refused / test |",
             "|---|---|---|---|"]
    for r in rows:
        ratio = ", ".join(r["ratio"]) if r["ratio"] else "–"
        detail = r["detail"].replace("|", "\\|")
        lines.append(f"| {r['plugin']} | {r['status']} | {ratio} | {detail} |")
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text("\n".join(lines) + "\n")


def add_parser(sub) -> None:
    p = sub.add_parser("coverage", help="one-plugin variants against Mitsuba: results/coverage.md")
    p.add_argument("--out", type=Path, default=REPO / "results" / "coverage.md", help="output (default: %(default)s)")
    p.add_argument("--seeds", type=int, default=8, help="independent renders per side (default: %(default)s)")
    p.add_argument("--spp", type=int, default=64, help="pt spp per seed; Mitsuba renders 4x (default: %(default)s)")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress lines")
    p.add_argument("--deps", help="(unused)")


def cmd_coverage(args, deps=None) -> int:
    if args.seeds < 3 or args.spp < 1:
        raise ValueError(f"--seeds must be >= 3 and --spp >= 1, got {args.seeds} and {args.spp}")
    show = None if args.quiet else (lambda label: print(f"coverage: {label}", file=sys.stderr, flush=True))
    rows = coverage_rows(seeds=args.seeds, spp=args.spp, progress=show)
    write_coverage(rows, args.out, seeds=args.seeds, spp=args.spp)
    bad = [r["plugin"] for r in rows if r["status"] == "MISMATCH"]
    print(f"{args.out}: {sum(r['status'] == 'parity' for r in rows)} at parity, "
          f"{sum(r['status'] == 'refused' for r in rows)} refused, {len(bad)} mismatched {bad}")
    return 1 if bad else 0
