"""Reports: tables and figures written from the results store only (the store is never changed).

For each scene of a profile, under ``results/<application>/<scene>/``:

* ``table.md`` / ``table.csv`` — per method and budget (equal-sample and equal-time): SMAPE mean ±
  std over seeds, the ratio of the mean SMAPE to the baseline's at the same budget, samples reached
  (at equal time), wall time and time per sample, in the application's budget unit (a method that
  counts in another unit says so in its cell); biased methods are labelled. Which baseline a row
  compares with, the unit and any extra metric come from the application's record
  (:class:`harness.registry.Application`). Where the renders record them (any application), the
  mean ``camera_rays_per_pixel`` counter beside the samples and the share of seeds whose render
  has ``heavy_tail`` = 1, marked ⚠ when any seed is flagged, with a legend
  (:data:`HEAVY_TAIL_LEGEND`).
* ``smape_time.png`` — SMAPE against wall time (log-log, error bars = std over seeds);
  ``smape_spp.png`` — SMAPE against samples (equal-sample budgets);
  ``grid.png`` — reference, each method's image and its per-pixel SMAPE map, SMAPE in the labels.

And ``results/README.md``: one summary table across applications, with links to the scene pages and
to the Fig. 2 study (``results/fig2/``, written by :mod:`harness.fig2`).
"""
from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from .store import ResultsStore

__all__ = ["summarise", "write_reports", "tonemap", "heavy_tail_cell", "HEAVY_TAIL_LEGEND"]

log = logging.getLogger("cmis_bench.report")

_TABLE_COLS = ["method", "role", "biased", "budget_kind", "budget_value", "seeds", "failed",
               "smape_mean", "smape_std", "baseline", "ratio_to_baseline", "samples_mean",
               "wall_time_mean", "wall_time_std", "time_per_sample_ms", "smape_chroma_mean",
               "smape_chroma_std", "sample_unit", "budget_unit", "heavy_tail_flagged",
               "heavy_tail_seeds", "heavy_tail_share", "camera_rays_per_pixel_mean"]

#: What a render's ``heavy_tail`` counter means (``transport.tail``), for the tables.
HEAVY_TAIL_LEGEND = ("⚠ heavy tail = share of seeds whose render was flagged: the Pareto k̂ of its "
                     "largest summands (a plane's contribution, or a pixel's value in one pass over its "
                     "8 × 8 block's mean) > "
                     "min(1 − 1/log10 n, 0.7) (n nonzero summands), or one summand > 50 % of the "
                     "image: that render rests on a few rare samples.")


def summarise(df):
    """Aggregate a store table (one scene) over seeds.

    Parameters
    ----------
    df : pandas.DataFrame
        Rows of :meth:`ResultsStore.read` for one profile and scene.

    Returns
    -------
    pandas.DataFrame
        One row per (method, budget kind, budget value) with the columns of ``table.csv``.
    """
    import pandas as pd
    if df.empty:
        return pd.DataFrame(columns=_TABLE_COLS)
    df = df.copy()
    for c in ("smape", "samples", "wall_time", "time_per_sample", "smape_chroma"):
        if c not in df:
            df[c] = np.nan
    ok = df[df["status"] == "ok"]
    keys = ["method", "budget_kind", "budget_value"]
    if "sample_unit" not in df:
        df["sample_unit"] = "spp"
    df["sample_unit"] = df["sample_unit"].fillna("spp")
    app = _application(df)
    # A scene's budgets are in its application's unit; a method that converts them (the
    # brute-force reference renders 64 planes' worth per spp) reports its own samples and unit.
    budget_unit = app.budget_unit if app is not None else df["sample_unit"].mode().iloc[0]
    meta = df.groupby("method").agg(role=("role", "first"), biased=("biased", "first"),
                                    baseline_of=("baseline_of", "first"),
                                    sample_unit=("sample_unit", "first"))
    agg = ok.groupby(keys).agg(seeds=("smape", "size"), smape_mean=("smape", "mean"),
                               smape_std=("smape", "std"), samples_mean=("samples", "mean"),
                               wall_time_mean=("wall_time", "mean"),
                               wall_time_std=("wall_time", "std"),
                               tps=("time_per_sample", "mean"),
                               smape_chroma_mean=("smape_chroma", "mean"),
                               smape_chroma_std=("smape_chroma", "std"))
    failed = df[df["status"] != "ok"].groupby(keys).size().rename("failed")
    out = agg.join(failed, how="outer").join(_counter_columns(ok, keys), how="left").reset_index()
    out["seeds"] = out["seeds"].fillna(0).astype(int)
    out["failed"] = out["failed"].fillna(0).astype(int)
    out["time_per_sample_ms"] = out.pop("tps") * 1e3
    out = out.join(meta, on="method")
    # ----- Ratio to the baseline at the same budget -----
    methods = set(out["method"])
    baselines = [m for m in meta.index if meta.loc[m, "role"] == "baseline"]
    default_base = (app.default_baseline if app is not None and app.default_baseline in methods
                    else None)

    def base_of(m):
        if meta.loc[m, "role"] == "reference":   # a cross-check, not a competitor
            return None
        b = meta.loc[m, "baseline_of"]
        if isinstance(b, str) and b in methods:
            return b
        return default_base

    out["baseline"] = out["method"].map(base_of)
    if app is not None and app.ratio_to == "strongest":
        compared = out["baseline"].notna()
        out.loc[compared, "baseline"] = _strongest_baselines(out[compared], baselines,
                                                             out.loc[compared, "baseline"])
    ref = out.set_index(keys)["smape_mean"]

    def ratio(r):
        if r["baseline"] is None or not isinstance(r["baseline"], str):
            return np.nan
        b = ref.get((r["baseline"], r["budget_kind"], r["budget_value"]), np.nan)
        return r["smape_mean"] / b if b and np.isfinite(b) else np.nan

    out["ratio_to_baseline"] = out.apply(ratio, axis=1)
    out["biased"] = out["biased"].fillna(False).astype(bool)
    out["budget_unit"] = budget_unit
    out = out.sort_values(["budget_kind", "budget_value", "method"],
                          key=lambda s: s.map({"samples": 0, "seconds": 1}) if s.name == "budget_kind"
                          else s)
    return out[_TABLE_COLS].reset_index(drop=True)


def _counter_columns(ok, keys):
    """Per cell, from the render counters any application may record: ``heavy_tail_flagged`` /
    ``heavy_tail_seeds`` / ``heavy_tail_share`` (seeds whose render has ``heavy_tail`` = 1, of
    those that report it) and ``camera_rays_per_pixel_mean``; NaN where no row carries them."""
    import pandas as pd
    cols = pd.DataFrame(index=pd.MultiIndex.from_frame(ok[keys].drop_duplicates()) if len(ok)
                        else pd.MultiIndex.from_tuples([], names=keys))
    if "counter_heavy_tail" in ok:
        flag = ok["counter_heavy_tail"]
        g = ok.assign(_seen=flag.notna(), _flag=flag == 1).groupby(keys)
        cols["heavy_tail_flagged"] = g["_flag"].sum().astype(float)
        cols["heavy_tail_seeds"] = g["_seen"].sum().astype(float)
        seen = cols["heavy_tail_seeds"] > 0
        for c in ("heavy_tail_flagged", "heavy_tail_seeds"):
            cols[c] = cols[c].where(seen)
        cols["heavy_tail_share"] = cols["heavy_tail_flagged"] / cols["heavy_tail_seeds"]
    if "counter_camera_rays_per_pixel" in ok:
        cols["camera_rays_per_pixel_mean"] = ok.groupby(keys)["counter_camera_rays_per_pixel"].mean()
    for c in ("heavy_tail_flagged", "heavy_tail_seeds", "heavy_tail_share", "camera_rays_per_pixel_mean"):
        if c not in cols:
            cols[c] = np.nan
    return cols


def heavy_tail_counts(rows) -> tuple[int, int] | None:
    """``(flagged, seen)``: seeds of ``rows`` whose render has ``heavy_tail`` = 1, of those that
    report it; None when no row carries the counter."""
    if rows is None or "counter_heavy_tail" not in rows:
        return None
    flag = rows["counter_heavy_tail"]
    return int((flag == 1).sum()), int(flag.notna().sum())


def related_results(results_dir: Path) -> tuple[Path | None, list[Path], Path | None]:
    """Reports beside ``results_dir``: the default profile's directory above it (when
    ``results_dir`` is a profile's, e.g. ``results/paper``), the profiles' directories inside it
    (``results/<profile>/`` with a README.md, not an application's or the Fig. 2 study's), and
    ``CLAIMS.md`` (here or above)."""
    from .registry import applications
    up = results_dir.parent
    parent = up if (up / "README.md").is_file() and (up / "index.html").is_file() else None
    subs = [d for d in sorted(results_dir.iterdir()) if (d / "README.md").is_file()
            and d.name not in applications() and d.name not in ("fig2", "html")] if results_dir.is_dir() else []
    claims = next((c for c in (results_dir / "CLAIMS.md", up / "CLAIMS.md") if c.is_file()), None)
    return parent, subs, claims


def _application(df):
    """The :class:`harness.registry.Application` of a scene's rows (None if undeclared)."""
    from .registry import applications
    names = set(df["application"].dropna()) if "application" in df else set()
    return applications().get(next(iter(names))) if len(names) == 1 else None


def _strongest_baselines(out, baselines, fallback):
    """Per row, the baseline with the lowest mean SMAPE in the row's cell (same budget kind and
    value); ``fallback`` where no baseline has a result in that cell."""
    b = out[out["method"].isin(baselines) & out["smape_mean"].notna()]
    best = b.loc[b.groupby(["budget_kind", "budget_value"])["smape_mean"].idxmin()]
    best = best.set_index(["budget_kind", "budget_value"])["method"]
    cells = list(zip(out["budget_kind"], out["budget_value"]))
    return [best.get(c, f) for c, f in zip(cells, fallback)]


# ----- Formatting -----
def _fmt(v, spec=".4f"):
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "–"
    return format(v, spec)


def _method_label(m: str, biased: bool) -> str:
    return f"{m} (biased)" if biased else m


#: Render counters reported per pixel and sample in the cost breakdown (counter name, label).
COST_COUNTERS = (("rays", "rays"), ("shadow_rays", "shadow rays"), ("smis_pdf_evals", "pdf evaluations"),
                 ("neighbours", "neighbours"))


def cost_breakdown(g) -> str:
    """A Markdown section: per method, at the largest equal-sample budget, the time per sample of
    each phase the renderer timed (``phase_*``: pass 1 vs pass 2 for path reuse) and the counters
    of :data:`COST_COUNTERS` per pixel and sample, means over the finished seeds. "" when no
    row timed phases."""
    ok = g[(g["status"] == "ok") & (g["budget_kind"] == "samples")]
    phases = [c for c in ok.columns if c.startswith("phase_") and ok[c].notna().any()]
    if ok.empty or not phases:
        return ""
    counters = [(f"counter_{k}", label) for k, label in COST_COUNTERS if f"counter_{k}" in ok and ok[f"counter_{k}"].notna().any()]
    units = str(ok["sample_unit"].iloc[0])
    unit = _singular(units)
    head = ([f"{c[len('phase_'):]} (ms/{unit})" for c in phases]
            + [f"{label} / pixel / {unit}" for _, label in counters])
    lines = ["## Cost per method", "",
             f"At the largest equal-sample budget: wall time per {unit} of each timed phase (pass1 is "
             f"path reuse's pass 1; the phases after it are pass 2), and work per pixel and {unit}; "
             "means over seeds, blank where a method has no such phase.", "",
             "| method | budget | " + " | ".join(head) + " |", "|---|---|" + "---|" * len(head)]
    for method, m in sorted(ok.groupby("method"), key=lambda kv: kv[0]):
        top = m[m["budget_value"] == m["budget_value"].max()]
        n = top["samples"].astype(float)
        per_pixel = n * top["width"].astype(float) * top["height"].astype(float)
        cells = [_fmt(float((top[c] / n).mean()) * 1e3, ".3g") if top[c].notna().any() else ""
                 for c in phases]
        cells += [_fmt(float((top[c] / per_pixel).mean()), ".3g") if top[c].notna().any() else ""
                  for c, _ in counters]
        lines.append(f"| {method} | {top['budget_value'].iloc[0]:g} {units} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n\n"


def _markdown_table(summary, title: str, note: str = "", *, chroma: bool = False) -> str:
    """Markdown tables; ``chroma`` adds the SMAPE on chromaticity (colour noise, the spectral
    application's claim)."""
    lines = [f"# {title}", ""]
    if note:
        lines += [note, ""]
    for kind, head in (("samples", "Equal sample count"), ("seconds", "Equal time")):
        s = summary[summary["budget_kind"] == kind]
        if s.empty:
            continue
        extra_head, extra_rule = (" chroma SMAPE |", "---|") if chroma else ("", "")
        rays = s["camera_rays_per_pixel_mean"].notna().any()
        tails = s["heavy_tail_seeds"].notna().any()
        unit = s["budget_unit"].iloc[0]
        lines += [f"## {head}", "",
                  "| budget | method | SMAPE (mean ± std) | × baseline |" + extra_head +
                  f" samples ({unit}) |" + (" camera rays / pixel |" if rays else "") +
                  f" time (s) | time per sample (ms/{_singular(unit)}) | seeds |" +
                  (" heavy tail |" if tails else ""),
                  "|---|---|---|---|" + extra_rule + "---|" + ("---|" if rays else "") +
                  "---|---|---|" + ("---|" if tails else "")]
        for _, r in s.iterrows():
            ratio = (f"{_fmt(r['ratio_to_baseline'], '.3f')} ({r['baseline']})"
                     if isinstance(r["baseline"], str) and r["baseline"] != r["method"] else "–")
            seeds = f"{r['seeds']}" + (f" ({r['failed']} failed)" if r["failed"] else "")
            extra = (f" {_fmt(r['smape_chroma_mean'])} ± {_fmt(r['smape_chroma_std'])} |" if chroma else "")
            budget = r["budget_unit"] if kind == "samples" else "s"
            # A method counting in another unit than the table's says so in its cells.
            own = r["sample_unit"] if r["sample_unit"] != r["budget_unit"] else ""
            samples = _fmt(r["samples_mean"], ".0f") + (f" {own}" if own else "")
            tps = _fmt(r["time_per_sample_ms"], ".3g") + (f" ms/{_singular(own)}" if own else "")
            ray_cell = f" {_fmt(r['camera_rays_per_pixel_mean'], '.0f')} |" if rays else ""
            tail_cell = f" {heavy_tail_cell(r)} |" if tails else ""
            lines.append(f"| {r['budget_value']:g} {budget} | {_method_label(r['method'], r['biased'])} "
                         f"| {_fmt(r['smape_mean'])} ± {_fmt(r['smape_std'])} | {ratio} |{extra} "
                         f"{samples} |{ray_cell} {_fmt(r['wall_time_mean'], '.2f')} | {tps} | {seeds} |"
                         f"{tail_cell}")
        lines.append("")
    if summary["heavy_tail_seeds"].notna().any():
        lines += [HEAVY_TAIL_LEGEND, ""]
    return "\n".join(lines) + "\n"


def heavy_tail_cell(r) -> str:
    """A summary row's heavy-tail cell: "⚠ 2/5 (40 %)" when any seed is flagged, "0/5" when none,
    "–" when its renders do not report the flag."""
    seen = r["heavy_tail_seeds"]
    if not (isinstance(seen, (int, float)) and np.isfinite(seen)) or seen <= 0:
        return "–"
    flagged = int(r["heavy_tail_flagged"])
    if flagged == 0:
        return f"0/{int(seen)}"
    return f"⚠ {flagged}/{int(seen)} ({100.0 * r['heavy_tail_share']:.0f} %)"


def _singular(unit: str) -> str:
    """Singular of a budget unit: "planes" -> "plane"; "spp" stays."""
    return unit[:-1] if unit.endswith("s") else unit


def tonemap(img: np.ndarray) -> np.ndarray:
    """Linear RGB -> displayable sRGB in [0, 1] (clip, then the sRGB transfer curve)."""
    x = np.clip(np.nan_to_num(np.asarray(img, np.float64)), 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _smape_map(ref, img):
    from .metrics import smape_map
    return np.asarray(smape_map(ref, img))


# ----- Figures -----
def _plot_curves(summary, kind: str, path: Path, title: str) -> bool:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    s = summary[(summary["budget_kind"] == kind) & (summary["seeds"] > 0)]
    if s.empty:
        return False
    fig, ax = plt.subplots(figsize=(5.2, 3.8), dpi=110)
    for m, g in s.groupby("method"):
        g = g.sort_values("budget_value")
        x = g["wall_time_mean"] if kind == "seconds" else g["samples_mean"]
        xerr = g["wall_time_std"].fillna(0) if kind == "seconds" else None
        ax.errorbar(x, g["smape_mean"], yerr=g["smape_std"].fillna(0), xerr=xerr, marker="o",
                    ms=4, capsize=3, label=_method_label(m, bool(g["biased"].iloc[0])))
    ax.set_xscale("log")
    ax.set_yscale("log")
    unit = s["budget_unit"].iloc[0] if "budget_unit" in s else "spp"
    ax.set_xlabel("wall time (s)" if kind == "seconds" else f"samples ({unit})")
    ax.set_ylabel("SMAPE")
    ax.set_title(title, fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return True


def _plot_grid(df, store: ResultsStore, path: Path, title: str) -> bool:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    ok = df[(df["status"] == "ok") & (df.get("has_image", True) == True)]  # noqa: E712
    if ok.empty:
        return False
    kind = "seconds" if (ok["budget_kind"] == "seconds").any() else "samples"
    ok = ok[ok["budget_kind"] == kind]
    ok = ok[ok["budget_value"] == ok["budget_value"].max()]
    ok = ok.sort_values("seed_index").groupby("method").head(1).sort_values("method")
    try:
        ref, _ = store.load_reference(ok["ref_key"].iloc[0])
    except (OSError, KeyError, ValueError):  # missing or damaged (StoreDamageError)
        return False
    n = len(ok)
    fig, axes = plt.subplots(2, n + 1, figsize=(2.2 * (n + 1), 4.6), dpi=110, squeeze=False)
    axes[0, 0].imshow(tonemap(ref))
    axes[0, 0].set_title("reference", fontsize=8)
    axes[1, 0].axis("off")
    app = _application(df)
    budget_unit = app.budget_unit if app is not None else "spp"
    imgs = [store.load_image(k) for k in ok["key"]]
    errs = [_smape_map(ref, img) for img in imgs]
    vmax = max(max(float(np.percentile(e, 99)) for e in errs), 1e-3)  # one scale for all maps
    for i, ((_, r), img, err) in enumerate(zip(ok.iterrows(), imgs, errs), start=1):
        label = _method_label(r["method"], bool(r["biased"]))
        unit = "s" if kind == "seconds" else budget_unit
        axes[0, i].imshow(tonemap(img))
        axes[0, i].set_title(f"{label}\n{r['budget_value']:g} {unit}, SMAPE {r['smape']:.4f}",
                             fontsize=7)
        im = axes[1, i].imshow(err, cmap="inferno", vmin=0, vmax=vmax)
        axes[1, i].set_title(f"per-pixel SMAPE (0–{vmax:.2g})", fontsize=7)
    for ax in axes.flat:
        ax.set_xticks([])
        ax.set_yticks([])
    fig.colorbar(im, ax=axes[1, n], fraction=0.046, pad=0.04)
    fig.suptitle(title, fontsize=9)
    fig.savefig(path)
    plt.close(fig)
    return True


def _options_note(df) -> str:
    """The options each method of a scene's rows ran with (the manifest's, e.g. tuned parameters)
    and, once, where they came from (their ``calibration`` option), as a note; "" if none has any."""
    import json
    if "method_options" not in df:
        return ""
    parts, sources = [], []
    for m, g in df.groupby("method"):
        raw = g["method_options"].dropna()
        opts = raw.iloc[0] if len(raw) else {}
        opts = json.loads(opts) if isinstance(opts, str) else dict(opts or {})
        src = opts.pop("calibration", None)
        if src and src not in sources:
            sources.append(src)
        if opts:
            parts.append(f"{m}: " + ", ".join(f"{k} = {v:g}" if isinstance(v, float) else f"{k} = {v}"
                                              for k, v in sorted(opts.items())))
    if not parts:
        return ""
    note = " Method options: " + "; ".join(parts) + "."
    return note + (" Parameters " + "; ".join(sources) + "." if sources else "")


# ----- The whole report -----
def write_reports(store: ResultsStore, results_dir: Path | str, *, profile: str = "quick",
                  figures: bool = True) -> list[Path]:
    """Write every scene's tables and figures and ``results/README.md`` from the store.

    Parameters
    ----------
    store : ResultsStore
    results_dir : path
        Usually ``results/``.
    profile : str
        Only rows of this profile are reported.
    figures : bool
        Also write the PNG figures.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    import pandas as pd
    results_dir = Path(results_dir)
    df = store.read(profile=profile)
    written: list[Path] = []
    summary_rows = []
    if not df.empty:
        for (app, scene), g in df.groupby(["application", "scene"]):
            out = results_dir / app / scene
            out.mkdir(parents=True, exist_ok=True)
            s = summarise(g)
            s.to_csv(out / "table.csv", index=False, float_format="%.6g")
            title = f"{scene} ({app}, profile '{profile}')"
            res = (f"{int(g['width'].dropna().iloc[0])}×{int(g['height'].dropna().iloc[0])}"
                   if "width" in g and g["width"].notna().any() else "?")
            note = (f"Resolution {res}; SMAPE on luminance against the Mitsuba reference; mean ± std "
                    f"over seeds. × baseline = mean SMAPE / the baseline's at the same budget "
                    f"(< 1 is better). Figures: [SMAPE vs time](smape_time.png), "
                    f"[SMAPE vs samples](smape_spp.png), [images](grid.png).")
            rec = _application(g)
            if rec is not None and rec.ratio_to == "strongest":
                note += (" Here × baseline is against the strongest baseline of each cell (the lowest "
                         "mean SMAPE among the baselines at that budget), named in brackets.")
            chroma = rec is not None and "smape_chroma" in rec.extra_metrics
            if chroma:
                note += (" chroma SMAPE = SMAPE on the chromaticity (r, g)/(r+g+b): colour noise, the "
                         "spectral application's claim.")
            note += _options_note(g)
            (out / "table.md").write_text(_markdown_table(s, title, note, chroma=chroma) + cost_breakdown(g))
            written += [out / "table.csv", out / "table.md"]
            if figures:
                if _plot_curves(s, "seconds", out / "smape_time.png", f"{scene}: equal time"):
                    written.append(out / "smape_time.png")
                if _plot_curves(s, "samples", out / "smape_spp.png", f"{scene}: equal samples"):
                    written.append(out / "smape_spp.png")
                if _plot_grid(g, store, out / "grid.png", title):
                    written.append(out / "grid.png")
            for kind in ("samples", "seconds"):
                sk = s[(s["budget_kind"] == kind) & (s["seeds"] > 0)]
                if sk.empty:
                    continue
                top = sk[sk["budget_value"] == sk["budget_value"].max()]
                for _, r in top.iterrows():
                    summary_rows.append({"application": app, "scene": scene, **r.to_dict()})
    written.append(_write_index(results_dir, pd.DataFrame(summary_rows), profile, df))
    log.info("report: %d file(s) under %s", len(written), results_dir)
    return written


def _write_index(results_dir: Path, summary, profile: str, df) -> Path:
    from .registry import applications
    results_dir.mkdir(parents=True, exist_ok=True)
    lines = ["# Results", "",
             f"Generated by `cmis-bench report --profile {profile}` from the results store; do not "
             "edit by hand. SMAPE (luminance) against stock Mitsuba 3 references, mean ± std over "
             "seeds, at the largest equal-sample and equal-time budget of each scene; × baseline "
             "is the ratio of mean SMAPEs at the same budget (< 1 is better). Methods marked "
             "*(biased)* are consistent but biased.", ""]
    import importlib.util
    if importlib.util.find_spec("harness.html_report") is not None:
        lines += ["Interactive page (image viewer with error maps, tables, plots): "
                  "[index.html](index.html), written by `cmis-bench report`.", ""]
    parent, subs, claims = related_results(results_dir)
    others = ([("default", "..")] if parent else []) + [(d.name, d.name) for d in subs]
    if others:
        lines += ["Other profiles: " + ", ".join(f"[{label}]({rel}/README.md)" for label, rel in others)
                  + (f" · the paper's claims with measured verdicts: [CLAIMS.md]({os.path.relpath(claims, results_dir)})"
                     if claims else ""), ""]
    fig2 = results_dir / "fig2"
    if fig2.is_dir():
        md = sorted(fig2.glob("*.md"))
        target = md[0].relative_to(results_dir).as_posix() if md else "fig2/"
        lines += ["## Fig. 2 — variance study (paper §3.3)", "",
                  f"See [{target}]({target}) (written by `harness.fig2`).", ""]
    if not summary.empty:
        lines += ["## Rendering applications", "",
                  "| application | scene | budget | method | SMAPE (mean ± std) | × baseline | "
                  "samples reached | seeds |", "|---|---|---|---|---|---|---|---|"]
        any_flagged = False
        for _, r in summary.iterrows():
            unit = r["budget_unit"] if r["budget_kind"] == "samples" else "s"
            link = f"[{r['scene']}]({r['application']}/{r['scene']}/table.md)"
            ratio = (_fmt(r["ratio_to_baseline"], ".3f")
                     if isinstance(r["baseline"], str) and r["baseline"] != r["method"] else "–")
            rec = applications().get(r["application"])
            if rec is not None and rec.ratio_to == "strongest" and ratio != "–":
                ratio += f" ({r['baseline']})"
            tail = heavy_tail_cell(r)
            flagged = tail.startswith("⚠")
            any_flagged = any_flagged or flagged
            lines.append(f"| {r['application']} | {link} | {r['budget_value']:g} {unit} | "
                         f"{_method_label(r['method'], bool(r['biased']))} | "
                         f"{_fmt(r['smape_mean'])} ± {_fmt(r['smape_std'])} | {ratio} | "
                         f"{_fmt(r['samples_mean'], '.0f')} {r['sample_unit']} | {int(r['seeds'])}"
                         + (f" ({tail} heavy tail)" if flagged else "") + " |")
        lines.append("")
        if any_flagged:
            lines += [HEAVY_TAIL_LEGEND, ""]
    else:
        lines += ["No rendering results in the store for this profile yet.", ""]
    if not df.empty and (df["status"] != "ok").any():
        bad = df[df["status"] != "ok"]
        lines += ["## Failed jobs", "", "| scene | method | budget | seed | error |",
                  "|---|---|---|---|---|"]
        for _, r in bad.sort_values(["scene", "method"]).head(50).iterrows():
            err = str(r.get("error", "")).replace("|", "\\|").replace("\n", " ")[:160]
            lines.append(f"| {r['scene']} | {r['method']} | {r['budget_value']:g} "
                         f"{r['budget_kind']} | {r['seed_index']} | {err} |")
        if len(bad) > 50:
            lines.append(f"| … | {len(bad) - 50} more | | | |")
        lines.append("")
    path = results_dir / "README.md"
    tmp = path.with_suffix(".md.tmp")
    tmp.write_text("\n".join(lines))
    os.replace(tmp, path)
    return path
