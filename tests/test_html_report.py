"""The interactive results page: encoding, metrics, the page's content, and a real
headless Chromium (Debian's ``chromium`` driven by Playwright's Python client with the system
browser; never ``playwright install``).

The store is fabricated through :meth:`ResultsStore.write`: one scene with a smooth reference and a
bright highlight (> 1, so exposure matters), two methods (``pt`` and a less noisy ``ours``), two
equal-sample budgets and one equal-time budget, three seeds. Everything is deterministic (fixed
seeds), so no check here is statistical.
"""
from __future__ import annotations

import base64
import os
import re
import tempfile
import zlib
from pathlib import Path

import numpy as np
import pytest

from harness.html_report import decode_half, encode_half, image_metrics, write_html_report
from harness.report import tonemap, write_reports
from harness.store import ResultsStore

REPO = Path(__file__).resolve().parent.parent
ARTIFACTS = REPO / "test-artifacts"
W, H = 48, 32
BUDGETS = [("samples", 4.0), ("samples", 16.0), ("seconds", 0.5)]
METHODS = {"pt": 0.5, "ours": 0.15}  # per-sample relative noise


def reference_image() -> np.ndarray:
    y, x = np.mgrid[0:H, 0:W] / np.array([H, W])[:, None, None]
    img = np.stack([0.15 + 0.6 * x, 0.1 + 0.5 * y, 0.3 + 0.2 * x * y], axis=-1)
    spot = np.exp(-(((x - 0.7) / 0.08) ** 2 + ((y - 0.35) / 0.12) ** 2))
    return (img + 6.0 * spot[..., None]).astype(np.float32)


def build_store(root: Path) -> tuple[ResultsStore, dict]:
    """Write the fabricated store; returns it and ``{(method, kind, value, seed): (key, image)}``."""
    store = ResultsStore(root)
    ref = reference_image()
    store.put_reference("refkey", ref, np.zeros_like(ref), spp=1024, variant="rgb",
                        mitsuba_variant="llvm_ad_rgb")
    rng = np.random.default_rng(20200719)
    made = {}
    for method, sigma in METHODS.items():
        for kind, value in BUDGETS:
            spp = value if kind == "samples" else 8.0
            for seed in range(3):
                img = (ref * (1 + sigma / np.sqrt(spp) * rng.standard_normal(ref.shape))
                       ).astype(np.float32)
                key = f"{method}-{kind}-{value:g}-{seed}"
                m = image_metrics(ref, img)
                store.write({"key": key, "profile": "quick", "scene": "toy", "application": "pt",
                             "method": method, "role": "baseline" if method == "pt" else "ours",
                             "biased": False, "baseline_of": "pt" if method == "ours" else None,
                             "budget_kind": kind, "budget_value": value, "seed_index": seed,
                             "status": "ok", "samples": int(spp), "passes": int(spp),
                             "wall_time": 0.01 * spp, "time_per_sample": 0.01,
                             "sample_unit": "spp", "width": W, "height": H, "ref_key": "refkey",
                             "metrics": m}, img)
                made[(method, kind, value, seed)] = (key, img)
    # A failed job is a row too; the page must survive it.
    store.write({"key": "failed-one", "profile": "quick", "scene": "toy", "application": "pt",
                 "method": "ours", "role": "ours", "biased": False, "baseline_of": "pt",
                 "budget_kind": "samples", "budget_value": 4.0, "seed_index": 3,
                 "status": "failed", "error": "RuntimeError: boom", "ref_key": "refkey"})
    return store, made


@pytest.fixture(scope="module")
def page(tmp_path_factory):
    """The store, ``results/`` with report.py's tables and plots, and the page."""
    root = tmp_path_factory.mktemp("html_report")
    store, made = build_store(root / "cache" / "store")
    results = root / "results"
    write_reports(store, results, profile="quick")
    out = write_html_report(store, results / "index.html", profile="quick")
    return {"root": root, "store": store, "made": made, "results": results, "out": out}


# ----- Without a browser -----
def test01_encode_roundtrip_bounds():
    rng = np.random.default_rng(1)
    img = np.exp(rng.uniform(-12, 9, (5, 7, 3)))  # 2^-17 .. 2^13: normal and subnormal halves
    img[0, 0] = [np.nan, np.inf, -1.0]
    dec = decode_half(encode_half(img), (5, 7))
    assert dec.dtype == np.float32 and dec.shape == (5, 7, 3)
    # NaN -> 0; inf -> the largest half with 7 mantissa bits (0x7BF8 = 65280), never inf.
    assert dec[0, 0].tolist() == [0.0, 65280.0, -1.0]
    normal = img[1:] >= 2 ** -14  # half-float normal range: relative error <= 2^-8 (7-bit mantissa)
    rel = np.abs(dec[1:] - img[1:]) / img[1:]
    assert rel[normal].max() <= 2 ** -8 * (1 + 1e-6)
    assert np.abs(dec[1:] - img[1:])[~normal].max() < 2 ** -22
    # The format the page decodes: zlib of n low bytes then n high bytes.
    raw = zlib.decompress(base64.b64decode(encode_half(np.full((1, 1, 3), 1.0))))
    assert raw == bytes([0, 0, 0, 0x3C, 0x3C, 0x3C])  # half(1.0) = 0x3C00


def test02_encode_rejects_bad_shapes():
    with pytest.raises(ValueError, match=r"an image must have shape \(H, W, 3\), got \(4, 4\)"):
        encode_half(np.zeros((4, 4)))
    with pytest.raises(ValueError, match="encoded image holds 3 half floats, expected 6"):
        decode_half(encode_half(np.zeros((1, 1, 3))), (1, 2))


def test03_image_metrics_hand_computed():
    ref = np.ones((1, 2, 3))
    img = np.stack([np.full(3, 3.0), np.zeros(3)])[None]  # luminance 3 and 0 against 1
    m = image_metrics(ref, img)
    # SMAPE: (|1-3|/(1+3) + |1-0|/(1+0)) / 2 = 0.75; relMSE: (3·4/1.01 + 3·1/1.01) / 6
    assert m["smape"] == pytest.approx(0.75, rel=1e-12)
    assert m["relmse"] == pytest.approx((12 / 1.01 + 3 / 1.01) / 6, rel=1e-12)
    with pytest.raises(ValueError, match=r"image shape \(1, 1, 3\) differs from the reference's"):
        image_metrics(ref, np.ones((1, 1, 3)))


def test04_bad_budgets_option(tmp_path):
    with pytest.raises(ValueError, match=r"budgets must be one of \['all', 'largest'\], got 'x'"):
        write_html_report(tmp_path / "store", tmp_path / "index.html", budgets="x")


def test05_empty_store_gives_a_page(tmp_path):
    out = write_html_report(tmp_path / "nostore", tmp_path / "r" / "index.html", exr_dir=None)
    assert "No rendering results in the store" in out.read_text()


def test06_page_is_static_and_complete(page):
    text = page["out"].read_text()
    assert not re.search(r"""(src|href)=["']?(https?:)?//""", text), "the page must be offline"
    data = page["results"] / "html" / "pt" / "toy" / "data.js"
    assert data.is_file() and 'src="html/pt/toy/data.js"' in text
    assert data.stat().st_size < 12 * 25_000  # 12 renders + reference of 48×32: small
    assert text.count('<table class="results"') == 2  # equal samples, equal time
    assert 'src="pt/toy/smape_time.png"' in text and 'src="pt/toy/smape_spp.png"' in text
    # EXRs of the shown renders, linked relative to the page.
    exrs = sorted((page["root"] / "cache" / "exr").glob("*.exr"))
    assert len(exrs) == len(METHODS) * len(BUDGETS)  # seed 0 of each cell
    assert "../cache/exr/" in data.read_text()
    # budgets="largest" keeps only the largest budget of each kind.
    small = write_html_report(page["store"], page["root"] / "small" / "index.html",
                              budgets="largest", exr_dir=None)
    js = (small.parent / "html" / "pt" / "toy" / "data.js").read_text()
    assert js.count('"budget_kind":') == len(METHODS) * 2


# ----- In a real browser -----
FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
         "--disable-background-networking", "--disable-component-update", "--disable-sync"]
CHROMIUM = "/usr/bin/chromium"


@pytest.fixture(scope="session")
def chromium():
    """Debian's Chromium, driven by the Playwright client (a dependency); ``make setup`` installs
    the browser when it can, and without it the test skips (a failure where skips fail, as in CI)."""
    from playwright import sync_api
    if not os.path.exists(CHROMIUM):
        pytest.skip(f"no browser: {CHROMIUM} is missing (`make setup` installs it when root with apt-get)")
    with tempfile.TemporaryDirectory(prefix="cmis-chromium-") as profile, \
            sync_api.sync_playwright() as p:
        ctx = p.chromium.launch_persistent_context(
            profile, executable_path=CHROMIUM, headless=True, args=FLAGS,
            viewport={"width": 1400, "height": 1000}, timeout=60_000)
        try:
            yield ctx
        finally:
            ctx.close()


def _canvas(pg, cls: str) -> str:
    return pg.eval_on_selector(f".viewer canvas.{cls}", "c => c.toDataURL()")


def _pixels(pg) -> np.ndarray:
    rgba = pg.eval_on_selector(
        ".viewer canvas.pane-image",
        "c => Array.from(c.getContext('2d').getImageData(0, 0, c.width, c.height).data)")
    return np.asarray(rgba, np.uint8).reshape(H, W, 4)[..., :3]


def test07_page_in_headless_chromium(page, chromium):
    pg = chromium.new_page()
    problems = []
    pg.on("console", lambda m: problems.append(f"console {m.type}: {m.text}")
          if m.type in ("error", "warning") else None)
    pg.on("pageerror", lambda e: problems.append(f"page error: {e}"))
    pg.on("requestfailed", lambda r: problems.append(f"request failed: {r.url}"))
    pg.goto(page["out"].as_uri())
    pg.wait_for_selector("body[data-ready='1']", timeout=20_000)
    made, ref = page["made"], reference_image()

    # ----- It opens on the largest budget of the last method; the numbers are the store's -----
    viewer = pg.locator(".viewer")
    assert pg.input_value(".viewer select.budget") == "0.5 s (equal time)"
    pg.select_option(".viewer select.budget", "16 spp")
    pg.select_option(".viewer select.method", "pt")
    smape_pt, img_pt = pg.inner_text(".stat-smape"), _canvas(pg, "pane-image")
    err_pt = _canvas(pg, "pane-error")
    _, im = made[("pt", "samples", 16.0, 0)]
    assert smape_pt == f"{image_metrics(ref, im)['smape']:.4f}"
    assert pg.inner_text(".stat-relmse") == f"{image_metrics(ref, im)['relmse']:.4f}"

    # ----- Another method changes the image, the error map and the SMAPE -----
    pg.select_option(".viewer select.method", "ours")
    _, im = made[("ours", "samples", 16.0, 0)]
    assert pg.inner_text(".stat-smape") == f"{image_metrics(ref, im)['smape']:.4f}" != smape_pt
    assert _canvas(pg, "pane-image") != img_pt and _canvas(pg, "pane-error") != err_pt
    assert viewer.get_attribute("data-showing") == "ours"
    # The page tone-maps the decoded data like report.tonemap (within one 8-bit step).
    expect = np.round(tonemap(decode_half(encode_half(im), (H, W))) * 255)
    assert np.abs(_pixels(pg).astype(int) - expect).max() <= 1

    # ----- Flip to the reference: hold R, then the toggle button -----
    img_ours = _canvas(pg, "pane-image")
    pg.hover(".viewer .frame >> nth=0")
    pg.keyboard.down("r")
    assert viewer.get_attribute("data-showing") == "reference"
    assert pg.inner_text(".stat-showing") == "reference"
    expect_ref = np.round(tonemap(decode_half(encode_half(ref), (H, W))) * 255)
    assert np.abs(_pixels(pg).astype(int) - expect_ref).max() <= 1
    pg.keyboard.up("r")
    assert viewer.get_attribute("data-showing") == "ours" and _canvas(pg, "pane-image") == img_ours
    pg.click(".viewer button.flip")
    assert viewer.get_attribute("data-showing") == "reference"
    pg.click(".viewer button.flip")
    assert viewer.get_attribute("data-showing") == "ours"
    pg.keyboard.press("[")  # previous method (two methods: back to pt)
    assert pg.input_value(".viewer select.method") == "pt"
    pg.keyboard.press("]")

    # ----- Exposure: -3 EV brings the highlight (6× the base) below white -----
    pg.fill(".viewer input.exposure", "-3")
    assert pg.inner_text(".viewer output.ev") == "-3.00 EV"
    expect = np.round(tonemap(decode_half(encode_half(im), (H, W)) * 2.0 ** -3) * 255)
    assert np.abs(_pixels(pg).astype(int) - expect).max() <= 1
    pg.fill(".viewer input.exposure", "0")

    # ----- Synchronised zoom and pan -----
    box = pg.locator(".viewer .frame").first.bounding_box()
    pg.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    pg.mouse.wheel(0, -400)
    pg.mouse.down()
    pg.mouse.move(box["x"] + box["width"] / 2 + 40, box["y"] + box["height"] / 2 + 20)
    pg.mouse.up()
    t_img, t_err = (pg.eval_on_selector(f".viewer canvas.{c}", "c => c.style.transform")
                    for c in ("pane-image", "pane-error"))
    assert float(viewer.get_attribute("data-zoom")) > 1.5
    assert t_img == t_err and "scale" in t_img
    assert "(" in pg.inner_text(".viewer .pixel")  # the pixel read-out follows the mouse

    # ----- The heat map's colour bar, the tables and the plots -----
    assert len(pg.locator(".viewer .colorbar .ticks span").all_inner_texts()) == 5
    rows = pg.locator("table.results tbody tr")
    assert rows.count() == len(METHODS) * len(BUDGETS)
    assert "± " in rows.first.inner_text()
    widths = pg.eval_on_selector_all("figure.plot img", "imgs => imgs.map(i => i.naturalWidth)")
    assert len(widths) == 2 and min(widths) > 100
    pg.keyboard.press("0")
    ARTIFACTS.mkdir(exist_ok=True)
    pg.screenshot(path=str(ARTIFACTS / "html_report.png"), full_page=True)
    pg.close()
    assert not problems, problems


def test08_heavy_tails_are_marked_in_the_page_tables(tmp_path, page):
    """A cell with a seed whose render has ``heavy_tail`` = 1 shows the share with a red ⚠ and the
    page gives the legend; the negative twins: the unflagged cell of the same table has no mark,
    and the fabricated store of the other tests (no such counter) gets no column and no legend."""
    from harness.report import HEAVY_TAIL_LEGEND
    store = ResultsStore(tmp_path / "store")
    for method, flags in (("flagged", [0, 1, 1]), ("clean", [0, 0, 0])):
        for seed, flag in enumerate(flags):
            store.write({"key": f"{method}-{seed}", "profile": "quick", "scene": "toy",
                         "application": "pt", "method": method, "role": "baseline", "biased": False,
                         "baseline_of": None, "budget_kind": "samples", "budget_value": 16.0,
                         "seed_index": seed, "status": "ok", "samples": 16, "wall_time": 0.1,
                         "time_per_sample": 0.01, "sample_unit": "spp", "metrics": {"smape": 0.1},
                         "counters": {"heavy_tail": float(flag), "camera_rays_per_pixel": 1.0}})
    text = write_html_report(store, tmp_path / "results" / "index.html", exr_dir=None).read_text()
    rows = re.findall(r"<tr[^>]*>.*?</tr>", text)
    flagged = next(r for r in rows if ">flagged<" in r)
    clean = next(r for r in rows if ">clean<" in r)
    assert '<span class="worse heavy-tail"' in flagged and "⚠ 2/3 (67 %)" in flagged
    assert "heavy-tail" not in clean and "⚠" not in clean and "<td class=\"num\">0/3</td>" in clean
    assert "<th>heavy tail</th>" in text and "<th>camera rays / pixel</th>" in text
    import html as html_lib
    assert html_lib.escape(HEAVY_TAIL_LEGEND) in text
    assert '<td class="budget">16 spp</td>' in text      # the budget in the application's unit
    other = page["out"].read_text()
    assert "<th>heavy tail</th>" not in other and html_lib.escape(HEAVY_TAIL_LEGEND) not in other


def test09_profile_pages_link_each_other_and_the_claims(tmp_path, page):
    """A second profile's report under ``results/<profile>/``: the default page and README link to
    it and to CLAIMS.md, and its own page and README link back."""
    store, results = page["store"], tmp_path / "results"
    paper = results / "paper"
    write_reports(store, paper, profile="quick")
    write_html_report(store, paper / "index.html", profile="quick", exr_dir=None)
    (results / "CLAIMS.md").parent.mkdir(parents=True, exist_ok=True)
    (results / "CLAIMS.md").write_text("# claims\n")
    write_reports(store, results, profile="quick")
    top = write_html_report(store, results / "index.html", profile="quick", exr_dir=None).read_text()
    assert 'href="paper/index.html"' in top and 'href="CLAIMS.md"' in top
    assert "[paper](paper/README.md)" in (results / "README.md").read_text()
    write_reports(store, paper, profile="quick")
    sub = write_html_report(store, paper / "index.html", profile="quick", exr_dir=None).read_text()
    assert 'href="../index.html"' in sub and 'href="../CLAIMS.md"' in sub
    readme = (paper / "README.md").read_text()
    assert "[default](../README.md)" in readme and "(../CLAIMS.md)" in readme
