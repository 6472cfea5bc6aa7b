"""One-off verbs on any Mitsuba scene file, no manifest needed.

* ``render SCENE.xml --method M (--spp N | --seconds S) [--seed K] -o out.exr``: one render of one
  method, written as a float32 EXR.
* ``compare SCENE.xml [--methods a,b | --application APP] (--spp N | --seconds S)``: the stock
  Mitsuba reference (rendered once, then read from the reference cache), every method that applies
  to the scene, and a table of their metrics against the reference (``harness.runner.score``),
  written with the images and a small HTML page to ``--out``.

A method that cannot honour the scene (a missing feature, a filter or medium it does not render)
is listed with its one-line reason instead of an image.
"""
from __future__ import annotations

import argparse
import html
import json
import sys
import time
from pathlib import Path

import numpy as np

__all__ = ["add_parsers", "cmd_render", "cmd_compare"]


def add_parsers(sub) -> None:
    """Add the ``render`` and ``compare`` sub-commands to ``cmis-bench``'s parser."""
    p = sub.add_parser("render", help="render one scene file with one method into an EXR")
    p.add_argument("scene", type=Path, help="Mitsuba 3 XML scene")
    p.add_argument("--method", required=True, help="registered method name (cmis-bench list)")
    _budget_args(p)
    p.add_argument("-o", "--out", type=Path, required=True, help="output EXR")
    p = sub.add_parser("compare", help="compare methods on one scene file against a Mitsuba reference")
    p.add_argument("scene", type=Path, help="Mitsuba 3 XML scene")
    p.add_argument("--methods", help="comma-separated method names (default: every method of --application)")
    p.add_argument("--application", default="pt", help="application whose methods run (default: %(default)s)")
    _budget_args(p)
    p.add_argument("--ref-spp", type=int, default=None, help="Mitsuba reference spp (default: 16x --spp, "
                                                               "at least 1024)")
    p.add_argument("--out", type=Path, default=None, help="output folder (default: results/compare/<scene>)")


def _budget_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--spp", type=int, help="samples per pixel (the method's sample unit)")
    g.add_argument("--seconds", type=float, help="wall-clock budget")
    p.add_argument("--seed", type=int, default=0, help="seed (default: %(default)s)")
    p.add_argument("--samples-per-pass", type=int, default=None, help="samples per progressive pass")
    p.add_argument("-v", "--verbose", action="count", default=0, help="more logging (-vv: debug)")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.add_argument("--deps", help=argparse.SUPPRESS)


def _budget(args):
    from transport.result import Budget
    if args.spp is not None:
        if args.spp < 1:
            raise ValueError(f"--spp must be >= 1, got {args.spp}")
        return Budget(samples=args.spp)
    if not args.seconds > 0:
        raise ValueError(f"--seconds must be > 0, got {args.seconds}")
    return Budget(seconds=args.seconds)


def _progress(label: str, budget, quiet: bool):
    """A one-line progress bar on stderr (samples done of the budget, or seconds spent)."""
    if quiet:
        return None
    t0 = time.perf_counter()

    def show(done, passes):
        if budget.samples is not None:
            frac = min(done / budget.samples, 1.0)
        else:
            frac = min((time.perf_counter() - t0) / budget.seconds, 1.0)
        bar = "#" * int(30 * frac)
        print(f"\r{label:>16} [{bar:<30}] {done} spp, {passes} passes", end="", file=sys.stderr, flush=True)
    return show


def _load(path: Path):
    from transport.scene import load_scene
    if not path.is_file():
        raise ValueError(f"scene file not found: {path}")
    return load_scene(path)


def _render_method(spec, scene, args, budget):
    opts = {} if args.samples_per_pass is None else {"samples_per_pass": args.samples_per_pass}
    renderer = spec.make(**opts)
    spec.check_applicable(scene.name, scene.features)
    result = renderer.render(scene, budget, seed=args.seed, progress=_progress(spec.name, budget, args.quiet))
    if not args.quiet:
        print(file=sys.stderr)            # end the progress line
    return result


def cmd_render(args, deps=None) -> int:
    """``cmis-bench render``: one method, one scene file, one EXR."""
    from harness.references import _write_exr
    from harness.registry import get_method
    budget = _budget(args)
    spec = get_method(args.method)
    scene = _load(args.scene)
    result = _render_method(spec, scene, args, budget)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    _write_exr(args.out, result.image)
    print(f"{args.out}: {spec.name}, {result.samples} spp in {result.passes} passes, {result.wall_time:.2f} s, "
          f"mean {np.asarray(result.image).reshape(-1, 3).mean(axis=0).round(5).tolist()}")
    return 0


def _methods(args):
    from harness.registry import get_method, methods_for
    if args.methods:
        return [get_method(m.strip()) for m in args.methods.split(",") if m.strip()]
    return methods_for(args.application)


def cmd_compare(args, deps=None) -> int:
    """``cmis-bench compare``: the Mitsuba reference and every requested method on one scene file;
    writes ``table.md``, ``table.json``, the EXRs and ``index.html`` under ``--out``."""
    from harness.references import _write_exr, render_reference
    from harness.runner import score
    from harness.stats import _srgb8
    budget = _budget(args)
    specs = _methods(args)
    scene = _load(args.scene)
    out = args.out or Path("results") / "compare" / args.scene.stem
    out.mkdir(parents=True, exist_ok=True)
    ref_spp = args.ref_spp or max(1024, 16 * (args.spp or 64))
    ref_spp -= ref_spp % 8
    from harness.registry import get_application
    variant = get_application(args.application).reference_variant
    print(f"Mitsuba reference: {ref_spp} spp ({variant})", file=sys.stderr)
    ref = render_reference(args.scene, spp=ref_spp, passes=8, seed=args.seed + 1000, variant=variant)
    _write_exr(out / "reference.exr", ref.image)
    rows = []
    for spec in specs:
        try:
            result = _render_method(spec, scene, args, budget)
        except Exception as e:  # noqa: BLE001 - a method that cannot honour the scene says why
            rows.append({"method": spec.name, "status": "refused", "reason": f"{type(e).__name__}: {e}"})
            continue
        _write_exr(out / f"{spec.name}.exr", result.image)
        m = score(ref.image, result.image)
        ratio = (np.asarray(result.image).reshape(-1, 3).mean(0) / np.maximum(ref.image.reshape(-1, 3).mean(0),
                                                                               1e-300))
        rows.append({"method": spec.name, "status": "ok", "spp": int(result.samples),
                     "seconds": round(float(result.wall_time), 3), "smape": m["smape"], "relmse": m["relmse"],
                     "mean_ratio": [round(float(x), 4) for x in ratio]})
        _save_png(out / f"{spec.name}.png", _srgb8(result.image))
    _save_png(out / "reference.png", _srgb8(ref.image))
    (out / "table.json").write_text(json.dumps(rows, indent=1))
    lines = ["| method | spp | seconds | SMAPE | relMSE | mean ours/Mitsuba (R, G, B) | note |",
             "|---|---|---|---|---|---|---|"]
    for r in rows:
        if r["status"] == "ok":
            lines.append(f"| {r['method']} | {r['spp']} | {r['seconds']} | {r['smape']:.4f} | {r['relmse']:.4g} | "
                         f"{tuple(r['mean_ratio'])} | |")
        else:
            lines.append(f"| {r['method']} | – | – | – | – | – | refused: {r['reason']} |")
    table = "\n".join(lines)
    (out / "table.md").write_text(f"# {args.scene.name}: methods against Mitsuba ({ref_spp} spp)\n\n{table}\n")
    _write_html(out, args.scene.name, table, rows)
    print(table)
    print(f"written to {out}/", file=sys.stderr)
    return 0


def _save_png(path: Path, rgb8: np.ndarray) -> None:
    from PIL import Image
    Image.fromarray(rgb8).save(path)


def _write_html(out: Path, title: str, table: str, rows) -> None:
    imgs = "".join(f'<figure><img src="{html.escape(r["method"])}.png" width="256"><figcaption>'
                   f'{html.escape(r["method"])}</figcaption></figure>' for r in rows if r["status"] == "ok")
    body = (f"<h1>{html.escape(title)}</h1><pre>{html.escape(table)}</pre>"
            f'<figure><img src="reference.png" width="256"><figcaption>Mitsuba</figcaption></figure>{imgs}')
    (out / "index.html").write_text(f"<!doctype html><meta charset='utf-8'><title>{html.escape(title)}</title>"
                                    f"<style>figure{{display:inline-block}}img{{image-rendering:pixelated}}</style>"
                                    f"{body}")
