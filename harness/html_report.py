"""The results page: one static, offline HTML file (``results/index.html``) built from the store.

For every application and scene of a profile the page has

* an **image viewer**: choose the method and budget, flip to the reference (hold ``R``, or toggle
  with ``T`` / the button), synchronised zoom (wheel) and pan (drag) across the image and
  error panes, an exposure control (applied in the page to the linear data), a per-pixel
  relative-error heat map with its colour bar, and the SMAPE and relMSE of the shown image;
* the **tables** of :func:`harness.report.summarise` (SMAPE mean ± std over seeds per method and
  budget, ratio to the baseline, samples, time per sample; where the renders record them, camera
  rays per pixel and the share of heavy-tailed seeds, marked ⚠, with the legend), equal-sample and
  equal-time;
* the **error-against-time plots** (the PNGs :mod:`harness.report` writes under
  ``results/<application>/<scene>/``; drawn here with the same code if they are missing);
* links to the EXR files: the cached Mitsuba reference, and a float EXR of every shown render
  (written to ``cache/exr/``, gitignored).

The page needs no server, no network and no framework: the vanilla JavaScript and CSS of
``harness/html_assets/`` are inlined, and each scene's images live in one small script
``results/html/<application>/<scene>/data.js`` (the page loads scripts, which browsers allow from
``file://``, unlike ``fetch``). An image is stored as linear RGB in IEEE half precision, rounded to
7 mantissa bits (relative error at most 2⁻⁸ ≈ 0.4 %, below an 8-bit display step), bytes
split into a low and a high plane, zlib-compressed and base64-encoded; the page inflates it with
the browser's ``DecompressionStream``. A 64×64 render takes about 22 kB. The SMAPE and relMSE
shown are computed here at full precision (the store's values when it has them); the heat map is
computed in the page from the decoded data.

Metrics (paper §3.5): SMAPE ``E = (1/P) Σ_i |r_i − e_i| / (|r_i| + |e_i|)`` on
luminance (0.21268 R + 0.7152 G + 0.0722 B), 0 where both are 0, no factor 2; relMSE
``(1/(3P)) Σ (e − r)² / (r² + ε)`` with ``ε = 10⁻²`` (``harness.metrics`` when present).
"""
from __future__ import annotations

import argparse
import base64
import html
import json
import logging
import math
import os
import zlib
from pathlib import Path
from typing import Any

import numpy as np

from .report import HEAVY_TAIL_LEGEND, heavy_tail_cell
from .store import ResultsStore

__all__ = ["write_html_report", "encode_half", "decode_half", "image_metrics", "main"]

log = logging.getLogger("cmis_bench.html_report")

ASSETS = Path(__file__).resolve().parent / "html_assets"
MANTISSA_BITS_DROPPED = 3  # half floats keep 7 of their 10 mantissa bits
_BUDGETS = ("all", "largest")


# ----- Image encoding (decoded by html_assets/viewer.js: decodeImage) -----
def encode_half(img: np.ndarray, *, drop_bits: int = MANTISSA_BITS_DROPPED) -> str:
    """Encode a linear RGB image for the page: rounded half floats, byte planes, zlib, base64.

    Parameters
    ----------
    img : array_like (H, W, 3)
        Linear radiance; NaN becomes 0 and ±inf the largest value kept (65280 for 3 bits).
    drop_bits : int
        Low mantissa bits of the half float rounded away (0–9). With 3 the values keep 8
        significant bits: relative error at most 2⁻⁸ in half precision's normal range
        (|x| ≥ 2⁻¹⁴), absolute error below 2⁻²² under it.

    Returns
    -------
    str
        Base64 of ``zlib(low bytes ‖ high bytes)`` of the ``H·W·3`` half floats in row-major
        (y, x, channel) order.
    """
    a = np.asarray(img, dtype=np.float64)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"an image must have shape (H, W, 3), got {a.shape}")
    if not 0 <= drop_bits <= 9:
        raise ValueError(f"drop_bits must be in 0..9, got {drop_bits}")
    # Round once, in float64, to 11 - drop_bits significant bits (exact in half precision over
    # its normal range; the cast then only rounds subnormals), capped at the largest such half.
    bits = 11 - drop_bits
    top = (2.0 - 2.0 ** (1 - bits)) * 2.0 ** 15
    a = np.nan_to_num(a, nan=0.0, posinf=top, neginf=-top)
    m, e = np.frexp(a)
    a = np.clip(np.ldexp(np.round(m * 2.0 ** bits) / 2.0 ** bits, e), -top, top)
    h = a.astype(np.float16).view(np.uint16)
    h = h.astype("<u2").reshape(-1)
    planes = np.concatenate([(h & 0xFF).astype(np.uint8), (h >> 8).astype(np.uint8)])
    return base64.b64encode(zlib.compress(planes.tobytes(), 9)).decode("ascii")


def decode_half(data: str, shape: tuple[int, int]) -> np.ndarray:
    """Inverse of :func:`encode_half` (the page does the same in JavaScript); returns float32."""
    raw = np.frombuffer(zlib.decompress(base64.b64decode(data)), np.uint8)
    n = shape[0] * shape[1] * 3
    if raw.size != 2 * n:
        raise ValueError(f"encoded image holds {raw.size // 2} half floats, expected {n} for "
                         f"shape {tuple(shape)}")
    h = raw[:n].astype(np.uint16) | (raw[n:].astype(np.uint16) << 8)
    return h.view(np.float16).astype(np.float32).reshape(shape[0], shape[1], 3)


# ----- Metrics of the shown image -----
def image_metrics(ref: np.ndarray, img: np.ndarray) -> dict[str, float]:
    """SMAPE (luminance) and relMSE of ``img`` against ``ref`` at full precision
    (:mod:`harness.metrics`, the same definitions as the tables)."""
    from . import metrics as M
    ref = np.asarray(ref, np.float64)
    img = np.asarray(img, np.float64)
    if ref.shape != img.shape:
        raise ValueError(f"image shape {img.shape} differs from the reference's {ref.shape}")
    return {"smape": float(M.smape(ref, img, mode="luminance")), "relmse": float(M.relmse(ref, img))}


# ----- Store access -----
def _reference_meta(store: ResultsStore, ref_key: str) -> dict:
    """The ``meta`` the runner stored with a reference (``spp``, ``variant``, ``path`` ...)."""
    path = store.refs_dir / f"{ref_key}.npz"
    try:
        with np.load(path) as z:
            return json.loads(str(z["meta"])) if "meta" in z.files else {}
    except (OSError, ValueError, KeyError):
        return {}


def _write_exr(path: Path, img: np.ndarray) -> bool:
    """:func:`harness.exr.write_exr`; False (a missing link, not a missing page) if it fails."""
    from .exr import write_exr
    try:
        write_exr(path, img)
        return True
    except Exception as e:  # noqa: BLE001 - OpenEXR missing, disk full ...
        log.warning("could not write %s: %s", path, e)
        return False


def _rel(target: Path, start: Path) -> str:
    return Path(os.path.relpath(Path(target).resolve(), Path(start).resolve())).as_posix()


def _budget_label(kind: str, value: float, unit: str = "spp") -> str:
    return f"{value:g} {unit}" if kind == "samples" else f"{value:g} s (equal time)"


def _finite(v) -> float | None:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return None
    return f if math.isfinite(f) else None


# ----- One scene -----
def _scene_data(store: ResultsStore, g, *, scene_id: str, budgets: str, seed_index: int | None,
                exr_dir: Path | None, page_dir: Path) -> dict | None:
    """The viewer's data of one scene: reference + one render per method × budget."""
    ok = g[(g["status"] == "ok")]
    if "has_image" in ok:
        ok = ok[ok["has_image"].fillna(False).astype(bool)]
    ok = ok[[(store.images_dir / f"{k}.npz").exists() for k in ok["key"]]]
    if ok.empty:
        return None
    ref_key = ok["ref_key"].value_counts().index[0]  # one reference per scene; others are stale
    ok = ok[ok["ref_key"] == ref_key]
    try:
        ref, _ = store.load_reference(ref_key)
    except (OSError, KeyError, ValueError) as e:  # missing or damaged (StoreDamageError)
        log.warning("scene %s: reference %s cannot be read (%s); no viewer", scene_id, ref_key, e)
        return None
    ref = np.asarray(ref, np.float32)
    if budgets == "largest":
        top = ok.groupby("budget_kind")["budget_value"].transform("max")
        ok = ok[ok["budget_value"] == top]
    if seed_index is None:
        first = ok.groupby(["method", "budget_kind", "budget_value"])["seed_index"].transform("min")
        ok = ok[ok["seed_index"] == first]
    else:
        ok = ok[ok["seed_index"] == seed_index]
    order = {"samples": 0, "seconds": 1}
    ok = ok.assign(_k=ok["budget_kind"].map(order)).sort_values(["_k", "budget_value", "method"])
    meta = _reference_meta(store, ref_key)
    ref_exr = meta.get("path")
    h, w = ref.shape[:2]
    images = []
    for _, r in ok.iterrows():
        img = np.asarray(store.load_image(r["key"]), np.float32)
        if img.shape != ref.shape:
            log.warning("scene %s: image %s has shape %s, the reference %s; left out", scene_id,
                        r["key"], img.shape, ref.shape)
            continue
        m = image_metrics(ref, img)
        smape, relmse = _finite(r.get("smape")), _finite(r.get("relmse"))  # the store's, if any
        exr_link = None
        if exr_dir is not None:
            p = exr_dir / f"{r['key']}.exr"
            if p.exists() or _write_exr(p, img):
                exr_link = _rel(p, page_dir)
        unit = r.get("sample_unit") if isinstance(r.get("sample_unit"), str) else "spp"
        images.append({
            "method": r["method"], "role": r.get("role"), "biased": bool(r.get("biased", False)),
            "budget_kind": r["budget_kind"], "budget_value": float(r["budget_value"]),
            "budget": _budget_label(r["budget_kind"], float(r["budget_value"]), unit),
            "seed_index": int(r["seed_index"]), "samples": _finite(r.get("samples")),
            "sample_unit": unit, "wall_time": _finite(r.get("wall_time")),
            "smape": smape if smape is not None else m["smape"],
            "relmse": relmse if relmse is not None else m["relmse"],
            "key": r["key"], "exr": exr_link, "data": encode_half(img)})
    if not images:
        return None
    return {
        "id": scene_id, "width": int(w), "height": int(h),
        "reference": {"data": encode_half(ref), "spp": meta.get("spp"),
                      "variant": meta.get("mitsuba_variant") or meta.get("variant"),
                      "exr": (_rel(Path(ref_exr), page_dir)
                              if isinstance(ref_exr, str) and ref_exr and Path(ref_exr).is_file()
                              else None)},
        "images": images,
    }


def _html_table(summary) -> str:
    """Equal-sample and equal-time tables of :func:`harness.report.summarise` as HTML."""
    parts = []
    for kind, head in (("samples", "Equal sample count"), ("seconds", "Equal time")):
        s = summary[summary["budget_kind"] == kind]
        if s.empty:
            continue
        rows = []
        rays = "camera_rays_per_pixel_mean" in s and s["camera_rays_per_pixel_mean"].notna().any()
        tails = "heavy_tail_seeds" in s and s["heavy_tail_seeds"].notna().any()
        for value, sb in s.groupby("budget_value", sort=True):
            best = sb["smape_mean"].min(skipna=True)
            for i, (_, r) in enumerate(sb.iterrows()):
                sm, sd = _finite(r["smape_mean"]), _finite(r["smape_std"])
                cls = ' class="best"' if sm is not None and sm == best else ""
                ratio = _finite(r["ratio_to_baseline"])
                rcls = "" if ratio is None else (" better" if ratio < 1 else (" worse" if ratio > 1
                                                                              else ""))
                base = r["baseline"] if isinstance(r["baseline"], str) else None
                rtxt = (f"{ratio:.3f} <span class=\"dim\">({html.escape(base)})</span>"
                        if ratio is not None and base and base != r["method"] else "–")
                name = html.escape(str(r["method"])) + (' <span class="tag">biased</span>'
                                                         if bool(r["biased"]) else "")
                seeds = f"{int(r['seeds'])}" + (f" ({int(r['failed'])} failed)"
                                                 if int(r["failed"]) else "")
                unit = r.get("budget_unit", "spp") if kind == "samples" else "s"
                budget = f"{value:g} {html.escape(str(unit))}" if i == 0 else ""
                ray_cell = (f"<td class=\"num\">{_fmt(r['camera_rays_per_pixel_mean'], '.0f')}</td>"
                            if rays else "")
                tail_cell = f"<td class=\"num\">{_heavy_tail_html(r)}</td>" if tails else ""
                rows.append(
                    f"<tr{cls}><td class=\"budget\">{budget}</td><td>{name}</td>"
                    f"<td class=\"num\">{_fmt(sm, '.4f')} ± {_fmt(sd, '.4f')}</td>"
                    f"<td class=\"num{rcls}\">{rtxt}</td>"
                    f"<td class=\"num\">{_fmt(r['samples_mean'], '.0f')}</td>{ray_cell}"
                    f"<td class=\"num\">{_fmt(r['wall_time_mean'], '.2f')}</td>"
                    f"<td class=\"num\">{_fmt(r['time_per_sample_ms'], '.3g')}</td>"
                    f"<td class=\"num\">{seeds}</td>{tail_cell}</tr>")
        parts.append(
            f"<h4>{head}</h4><table class=\"results\" data-kind=\"{kind}\"><thead><tr>"
            "<th>budget</th><th>method</th><th>SMAPE (mean ± std)</th><th>× baseline</th>"
            "<th>samples</th>" + ("<th>camera rays / pixel</th>" if rays else "") +
            "<th>time (s)</th><th>time/sample (ms)</th><th>seeds</th>" +
            ("<th>heavy tail</th>" if tails else "") +
            "</tr></thead><tbody>" + "".join(rows) + "</tbody></table>")
    if "heavy_tail_seeds" in summary and summary["heavy_tail_seeds"].notna().any():
        parts.append(f"<p class=\"dim legend\">{html.escape(HEAVY_TAIL_LEGEND)}</p>")
    return "".join(parts) or "<p class=\"dim\">No finished jobs.</p>"


def _heavy_tail_html(r) -> str:
    """The heavy-tail cell (:func:`harness.report.heavy_tail_cell`), the warning mark in red."""
    text = html.escape(heavy_tail_cell(r))
    if text.startswith("⚠"):
        return f'<span class="worse heavy-tail" title="{html.escape(HEAVY_TAIL_LEGEND)}">{text}</span>'
    return text


def _fmt(v, spec: str) -> str:
    f = _finite(v)
    return "–" if f is None else format(f, spec)


def _plots(summary, app: str, scene: str, results_dir: Path, html_dir: Path,
           page_dir: Path) -> list[tuple[str, str]]:
    """``(relative src, caption)`` of the scene's SMAPE plots; drawn here if report.py has not."""
    out = []
    for name, kind, caption in (("smape_time.png", "seconds", "SMAPE against wall time"),
                                ("smape_spp.png", "samples", "SMAPE against samples")):
        p = results_dir / app / scene / name
        if not p.is_file():
            q = html_dir / app / scene / name
            try:
                from .report import _plot_curves  # the same figure as results/<app>/<scene>/
                q.parent.mkdir(parents=True, exist_ok=True)
                if not _plot_curves(summary, kind, q, f"{scene}: "
                                    f"{'equal time' if kind == 'seconds' else 'equal samples'}"):
                    continue
            except ImportError:
                continue
            p = q
        out.append((_rel(p, page_dir), caption))
    return out


def _colormap(name: str = "inferno", n: int = 256) -> list[str]:
    """``n`` hex colours of a matplotlib colour map (the heat map's and colour bar's palette)."""
    try:
        from matplotlib import colormaps
        rgb = colormaps[name](np.linspace(0, 1, n))[:, :3]
    except ImportError:  # a grey ramp
        rgb = np.repeat(np.linspace(0, 1, n)[:, None], 3, axis=1)
    q = np.round(rgb * 255).astype(int)
    return ["#%02x%02x%02x" % tuple(c) for c in q]


def _json_script(obj: Any) -> str:
    """JSON safe inside a ``<script>`` element."""
    return (json.dumps(obj, separators=(",", ":"), ensure_ascii=True, allow_nan=False)
            .replace("</", "<\\/").replace("<!--", "<\\!--"))


def _app_title(app: str) -> str:
    """The application's declared title (its own name for an undeclared one)."""
    from .registry import applications
    rec = applications().get(app)
    return rec.title if rec is not None else app


def _app_rank(app: str) -> int:
    """Applications in their declared order, then undeclared ones."""
    from .registry import application_names
    names = application_names()
    return names.index(app) if app in names else len(names)


def _slug(s: str) -> str:
    return "".join(c if c.isalnum() or c in "-_" else "-" for c in s)


# ----- The page -----
def write_html_report(store_or_dir: ResultsStore | Path | str, out: Path | str = Path(
        "results/index.html"), *, profile: str = "quick", results_dir: Path | str | None = None,
        budgets: str = "all", seed_index: int | None = None,
        exr_dir: Path | str | None = "default", title: str | None = None) -> Path:
    """Write the interactive results page and its per-scene image data.

    Parameters
    ----------
    store_or_dir : ResultsStore or path
        The results store (or its directory, e.g. ``cache/store``); only read.
    out : path
        The page, usually ``results/index.html``; its data go to ``<out.parent>/html/``.
    profile : str
        Only rows of this profile are shown.
    results_dir : path, optional
        Where :func:`harness.report.write_reports` wrote ``<application>/<scene>/*.png`` and the
        tables (default: ``out.parent``); plots missing there are drawn under ``html/``.
    budgets : {"all", "largest"}
        Renders in the viewer: every budget, or the largest equal-sample and equal-time budget
        only (a smaller ``results/``).
    seed_index : int, optional
        Seed of the renders in the viewer (default: the lowest finished seed of each cell).
    exr_dir : path or None
        Where float EXRs of the shown renders are written and linked (default:
        ``<store>/../exr``, i.e. ``cache/exr``); ``None`` writes none.
    title : str, optional
        Page title.

    Returns
    -------
    pathlib.Path
        The page written.
    """
    import pandas as pd
    from .report import summarise
    if budgets not in _BUDGETS:
        raise ValueError(f"budgets must be one of {list(_BUDGETS)}, got {budgets!r}")
    store = store_or_dir if isinstance(store_or_dir, ResultsStore) else ResultsStore(store_or_dir)
    out = Path(out)
    page_dir = out.parent
    page_dir.mkdir(parents=True, exist_ok=True)
    results_dir = Path(results_dir) if results_dir is not None else page_dir
    html_dir = page_dir / "html"
    if exr_dir == "default":
        exr_dir = store.root.parent / "exr"
    exr_dir = Path(exr_dir) if exr_dir is not None else None
    df = store.read(profile=profile)
    title = title or f"cmis-bench results — profile '{profile}'"

    sections, toc, scripts, written = [], {}, [], set()
    if not df.empty:
        groups = sorted(df.groupby(["application", "scene"], sort=True),
                        key=lambda kv: (_app_rank(kv[0][0]), kv[0][1]))
        for (app, scene), g in groups:
            sid = f"{_slug(app)}--{_slug(scene)}"
            toc.setdefault(app, []).append((sid, scene))
            s = summarise(g)
            data = _scene_data(store, g, scene_id=sid, budgets=budgets, seed_index=seed_index,
                               exr_dir=exr_dir, page_dir=page_dir)
            if data is not None:
                js = html_dir / _slug(app) / _slug(scene) / "data.js"
                js.parent.mkdir(parents=True, exist_ok=True)
                tmp = js.with_name(".data.js.tmp")
                tmp.write_text(f"CMIS.addScene({_json_script(data)});\n")
                os.replace(tmp, js)
                written.add(js.resolve())
                scripts.append(_rel(js, page_dir))
            plots = _plots(s, app, scene, results_dir, html_dir, page_dir)
            sections.append(_section_html(app, scene, sid, g, s, data, plots, results_dir,
                                          page_dir))
    _remove_stale(html_dir, written)
    body = _page_html(title, profile, toc, sections, scripts, results_dir, page_dir,
                      empty=df.empty)
    tmp = out.with_name(f".{out.name}.tmp")
    tmp.write_text(body, encoding="utf-8")
    os.replace(tmp, out)
    log.info("results page: %s (%d scene(s), %d with images)", out, len(sections), len(scripts))
    return out


def _remove_stale(html_dir: Path, keep: set) -> None:
    """Delete ``data.js`` files of scenes no longer in the store (only files this module writes)."""
    if not html_dir.is_dir():
        return
    for f in html_dir.rglob("data.js"):
        if f.resolve() not in keep:
            f.unlink()


def _section_html(app, scene, sid, g, summary, data, plots, results_dir, page_dir) -> str:
    e = html.escape
    n_ok = int((g["status"] == "ok").sum())
    n_fail = int((g["status"] != "ok").sum())
    res = ""
    if "width" in g and g["width"].notna().any():
        res = f"{int(g['width'].dropna().iloc[0])}×{int(g['height'].dropna().iloc[0])}, "
    methods = sorted(set(g["method"]))
    facts = (f"{res}{len(methods)} method(s), {n_ok} finished job(s)"
             + (f", <span class=\"worse\">{n_fail} failed</span>" if n_fail else ""))
    links = []
    for name, label in (("table.md", "table (Markdown)"), ("table.csv", "table (CSV)"),
                        ("grid.png", "image grid")):
        p = results_dir / app / scene / name
        if p.is_file():
            links.append(f'<a href="{e(_rel(p, page_dir))}">{label}</a>')
    if data is not None and data["reference"]["exr"]:
        links.append(f'<a href="{e(data["reference"]["exr"])}">reference EXR</a>')
    viewer = (f'<div class="viewer" data-scene="{e(sid)}"><p class="dim">Loading images…</p></div>'
              if data is not None else
              '<p class="dim">No stored images for this scene (failed jobs or a missing '
              'reference).</p>')
    figs = "".join(f'<figure class="plot"><img src="{e(src)}" alt="{e(cap)}" loading="lazy">'
                   f'<figcaption>{e(cap)}</figcaption></figure>' for src, cap in plots)
    return (f'<section class="scene" id="{e(sid)}"><h2>{e(scene)} '
            f'<span class="app">{e(app)}</span></h2>'
            f'<p class="facts">{facts}{" · " + " · ".join(links) if links else ""}</p>'
            f'{_options_html(g)}'
            f'{viewer}<div class="below"><div class="tables"><h3>Tables</h3>'
            f'{_html_table(summary)}</div>'
            f'<div class="plots"><h3>Plots</h3>{figs or "<p class=dim>No plots.</p>"}</div>'
            f'</div></section>')


def _options_html(g) -> str:
    """The methods' options and their provenance (:func:`harness.report._options_note`), if any."""
    from .report import _options_note
    note = _options_note(g).strip()
    return f'<p class="facts dim">{html.escape(note)}</p>' if note else ""


def _related_pages(page_dir: Path) -> list[str]:
    """Links to the other profiles' pages and to ``CLAIMS.md``
    (:func:`harness.report.related_results`)."""
    from .report import related_results
    e = html.escape
    parent, subs, claims = related_results(page_dir)
    links = [f'<a href="{e(_rel(parent / "index.html", page_dir))}">results page of the default profile</a>'] if parent else []
    links += [f'<a href="{e(_rel(d / "index.html", page_dir))}">results page of profile \'{e(d.name)}\'</a>'
              for d in subs if (d / "index.html").is_file()]
    if claims:
        links.append(f'<a href="{e(_rel(claims, page_dir))}">the paper\'s claims, measured verdicts (CLAIMS.md)</a>')
    return links


def _page_html(title, profile, toc, sections, scripts, results_dir, page_dir, *, empty) -> str:
    e = html.escape
    css = (ASSETS / "viewer.css").read_text()
    js = (ASSETS / "viewer.js").read_text()
    nav = []
    for app, scenes in toc.items():
        items = "".join(f'<li><a href="#{e(sid)}">{e(sc)}</a></li>' for sid, sc in scenes)
        nav.append(f'<li><span class="navapp">{e(_app_title(app))}</span>'
                   f'<ul>{items}</ul></li>')
    extra = []
    readme = results_dir / "README.md"
    if readme.is_file():
        extra.append(f'<a href="{e(_rel(readme, page_dir))}">summary table (README.md)</a>')
    extra += _related_pages(page_dir)
    fig2 = results_dir / "fig2"
    fig2_html = ""
    if fig2.is_dir():
        pngs = sorted(fig2.glob("*.png"))
        mds = sorted(fig2.glob("*.md"))
        if mds:
            extra.append(f'<a href="{e(_rel(mds[0], page_dir))}">Fig. 2 study</a>')
        if pngs:
            figs = "".join(f'<figure class="plot"><img src="{e(_rel(p, page_dir))}" '
                           f'alt="{e(p.stem)}" loading="lazy"><figcaption>{e(p.stem)}'
                           f'</figcaption></figure>' for p in pngs)
            fig2_html = (f'<section class="scene" id="fig2"><h2>Fig. 2 — variance study '
                         f'<span class="app">paper §3.3</span></h2><div class="plots wide">'
                         f'{figs}</div></section>')
            nav.append('<li><a href="#fig2">Fig. 2 study</a></li>')
    config = {"colormap": _colormap(), "profile": profile}
    data_tags = "".join(f'<script src="{e(s)}"></script>' for s in scripts)
    none = ('<p class="dim">No rendering results in the store for this profile yet: run '
            '<code>cmis-bench sweep</code>.</p>' if empty else "")
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{e(title)}</title><link rel="icon" href="data:,">
<style>{css}</style></head>
<body><header><h1>{e(title)}</h1>
<p>Renders of every method against the stock Mitsuba 3 reference of each scene. SMAPE on
luminance, (1/P) Σ |r − e| / (|r| + |e|) (paper §3.5); relMSE = mean (e − r)² / (r² + 0.01).
Tables: mean ± std over seeds; × baseline &lt; 1 is better. {" · ".join(extra)}</p>
<p class="keys"><kbd>R</kbd> hold: reference · <kbd>T</kbd> toggle reference ·
<kbd>[</kbd> <kbd>]</kbd> previous / next method · <kbd>-</kbd> <kbd>=</kbd> exposure ·
<kbd>E</kbd> error map metric · <kbd>0</kbd> reset zoom · wheel: zoom · drag: pan ·
keys act on the viewer under the mouse (or the last one used)</p>
</header>
<nav><ul>{"".join(nav)}</ul></nav>
<main>{none}{"".join(sections)}{fig2_html}</main>
<script>window.CMIS_CONFIG = {_json_script(config)};</script>
<script>{js}</script>
{data_tags}
<script>CMIS.start();</script>
</body></html>
"""


# ----- Command line (``python -m harness.html_report``) -----
def main(argv: list[str] | None = None) -> int:
    """Write the page from a store: ``python -m harness.html_report [--store DIR] [--out FILE]``."""
    repo = Path(__file__).resolve().parent.parent
    ap = argparse.ArgumentParser(prog="python -m harness.html_report",
                                 description="Write the interactive results page from the store.")
    ap.add_argument("--store", type=Path, default=repo / "cache" / "store")
    ap.add_argument("--out", type=Path, default=repo / "results" / "index.html")
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--results", type=Path, help="where report.py wrote tables and plots "
                                                  "(default: the page's folder)")
    ap.add_argument("--budgets", choices=_BUDGETS, default="all")
    ap.add_argument("--no-exr", action="store_true", help="write and link no EXR files")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    write_html_report(args.store, args.out, profile=args.profile, results_dir=args.results,
                      budgets=args.budgets, exr_dir=None if args.no_exr else "default")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
