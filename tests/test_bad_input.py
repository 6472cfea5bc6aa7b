"""Bad input never yields a silently wrong result: one test per bad input of the bad-input probe
(``../shared/reviews/bad-input.md``) that was a silent wrong result, a deferred failure, a
traceback or a hang, plus a fuzz test of the results store.

Each test asserts either the one-line error naming the problem (status 2 on the command line, a
``ValueError`` through the API) or the right result. The command-line and store tests run in the
dummy world of ``tests/harness_dummy.py``; the scene tests load real (tiny) scenes.
"""
from __future__ import annotations

import json
import math
import re
import time
from pathlib import Path

import numpy as np
import pytest

import harness_dummy as D
from harness import cli
from harness.metrics import luminance as luminance_of
from harness.manifest import load_manifests
from harness.runner import RADIANCE_LIMIT, out_of_range, plan_sweep, run_sweep
from harness.store import ResultsStore, StoreDamageError
from test_harness import _GOOD, _manifest_refused
from transport.errors import SceneError
from transport.result import Budget

REPO = Path(__file__).resolve().parent.parent
CBOX = REPO / "scenes" / "pt" / "cbox_diffuse.xml"


@pytest.fixture
def world(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", f"{Path(__file__).parent}:{REPO}")
    return tmp_path


def _cli(capsys, argv, sd=None, store=None):
    """Run the CLI on the dummy world; returns (status, stderr lines)."""
    extra = ["--deps", "harness_dummy:DEPS", "-q"]
    if sd is not None:
        extra += ["--scenes-dir", str(sd)]
    if store is not None:
        extra += ["--store", str(store)]
    rc = cli.main(argv + extra)
    err = [x for x in capsys.readouterr().err.splitlines() if x.strip()]
    return rc, err


def _one_line_error(rc, err, *needles):
    assert rc == 2, (rc, err)
    assert len(err) == 1 and "Traceback" not in err[0], err
    for n in needles:
        assert n in err[0], (n, err[0])


# ----- Command-line budgets and limits: the manifest's checks, before any work -----
@pytest.mark.parametrize("flags, needles", [
    (["--samples", "0"], ["--samples must be a positive integer, got 0"]),
    (["--seconds", "-1", "--budget-kind", "seconds"], ["--seconds must be a positive finite"]),
    (["--seconds", "-1"], ["--seconds must be a positive finite number, got -1.0"]),
    (["--resolution", "0", "0"], ["--resolution must be [width, height] of positive", "[0, 0]"]),
    (["--resolution", "0", "16"], ["--resolution", "[0, 16]"]),
    (["--resolution", "-4", "16"], ["--resolution", "[-4, 16]"]),
    (["--reference-spp", "0"], ["--reference-spp must be a positive integer, got 0"]),
    (["--reference-spp", "7"], ["--reference-spp must be a multiple of the reference passes (8)"]),
    (["--time-limit", "-1"], ["--time-limit must be a positive number of minutes, got -1",
                              "leave it out for no limit"]),
    (["--time-limit", "0"], ["--time-limit must be a positive number of minutes, got 0"]),
    (["--root-seed", "-1"], ["--root-seed must be a non-negative integer, got -1"]),
    (["--jobs", "-1"], ["--jobs must be >= 1"]),
    (["--job-timeout", "0"], ["--job-timeout must be a positive number of seconds"]),
    (["--scheduler", "tcp://127.0.0.1:notaport"], ["--scheduler", "tcp://HOST:PORT"]),
])
def test_cli_flag_values_rejected_up_front(world, capsys, flags, needles):
    sd = D.write_world(world)
    store = world / "store"
    rc, err = _cli(capsys, ["sweep", "--no-progress"] + flags, sd, store)
    _one_line_error(rc, err, *needles)
    assert not (store / "refs").exists() and not (store / "rows").exists()  # nothing ran


def test_scheduler_at_a_closed_port_fails_fast_in_one_line(world, capsys):
    sd = D.write_world(world)
    t0 = time.monotonic()
    rc, err = _cli(capsys, ["sweep", "--no-progress", "--scheduler", "tcp://127.0.0.1:1"], sd,
                   world / "store")
    _one_line_error(rc, err, "--scheduler tcp://127.0.0.1:1: cannot connect")
    assert time.monotonic() - t0 < cli.SCHEDULER_CONNECT_S + 5
    assert not (world / "store" / "refs").exists()  # before the references


def test_unwritable_store_is_one_line_before_any_reference(world, capsys):
    # (Probed with a mode-555 directory as a non-root user; a path under a regular file fails
    # the same way for every user, root included.)
    sd = D.write_world(world)
    (world / "a_file").write_text("x")
    rc, err = _cli(capsys, ["sweep", "--no-progress"], sd, world / "a_file" / "store")
    _one_line_error(rc, err, "--store", "cannot be written")


def test_traceback_only_with_verbose(world, capsys, monkeypatch):
    sd = D.write_world(world)

    def boom(*a, **k):
        raise RuntimeError("internal failure")
    monkeypatch.setattr(cli, "cmd_list", boom)
    monkeypatch.setitem(cli.COMMANDS, "list", boom)
    rc, err = _cli(capsys, ["list"], sd)
    assert rc == 1 and len(err) == 1 and "RuntimeError: internal failure" in err[0]
    rc = cli.main(["list", "--scenes-dir", str(sd), "-v"])
    assert rc == 1 and "Traceback" in capsys.readouterr().err


# ----- Scenes and manifests that fail to load, or give no job -----
def test_scene_that_fails_to_load_stops_sweep_and_compile(world, capsys):
    sd = D.write_world(world)
    (sd / "pt" / "b.json").write_text("{ not json")
    for verb in ("sweep", "compile", "refs"):
        rc, err = _cli(capsys, [verb] + (["--no-progress"] if verb == "sweep" else []), sd,
                       world / "store")
        _one_line_error(rc, err, "scene 'b'", "cannot be loaded")
    assert not (world / "store" / "rows").exists()


def test_manifest_whose_methods_are_all_unregistered(world, capsys):
    sd = D.write_world(world, methods=["nosuch_method"])
    rc, err = _cli(capsys, ["sweep", "--no-progress"], sd, world / "store")
    _one_line_error(rc, err, "no job to run", "nosuch_method")


@pytest.mark.parametrize("verb", ["list", "sweep"])
def test_scenes_dir_missing_or_a_file(world, capsys, verb):
    (world / "f.xml").write_text("<scene/>")
    for target, needle in ((world / "nope", "does not exist"), (world / "f.xml", "not a directory"),
                           (world, "holds no scene manifest")):
        rc, err = _cli(capsys, [verb], target, world / "store")
        _one_line_error(rc, err, "scenes directory", needle)


@pytest.mark.parametrize("text, match", [
    (_GOOD.replace("samples = [1]", "seconds = [inf]"),
     r"key 'seconds' must be a positive finite number, got inf"),
    (_GOOD.replace("reference_spp = 16", "reference_spp = 10"),
     r"key 'reference_spp' must be a multiple of the reference passes \(8\), got 10"),
    (_GOOD.replace('application = "pt"\n', 'application = "pt"\nreference = { integrator = '
                                           '{ type = "nosuch_integrator" } }\n'),
     r"key 'reference\.integrator\.type' is 'nosuch_integrator': Mitsuba has no integrator"),
])
def test_manifest_values_that_used_to_fail_later(tmp_path, text, match):
    _manifest_refused(tmp_path, text, match)


# ----- Method options -----
def test_every_registered_method_rejects_an_unknown_option():
    from harness.registry import load_all
    specs = load_all()
    assert len(specs) >= 20
    for name, spec in specs.items():
        valid = spec.accepted_options()
        assert valid and set(spec.options) <= valid, name
        with pytest.raises(ValueError, match=r"has no option\(s\) \['frobnicate'\]; valid: \["):
            spec.make(frobnicate=3)
        with pytest.raises(ValueError, match=rf"method {name!r} has no option"):
            spec.check_options({"frobnicate": 3})
        spec.check_options({k: v for k, v in spec.options.items()})  # the defaults are valid
        spec.make()


def test_unknown_method_option_in_a_manifest_stops_the_plan(tmp_path):
    (tmp_path / "t.toml").write_text(
        f'[scene.case]\nfile = "{CBOX}"\napplication = "pt"\nmethods = ["pt"]\n'
        'method_options = { pt = { frobnicate = 3 } }\n'
        '[scene.case.profile.quick]\nresolution = [4, 4]\nreference_spp = 16\nsamples = [2]\n')
    with pytest.raises(ValueError, match=r"t\.toml: \[scene\.case\] key 'method_options': method "
                                         r"'pt' has no option\(s\) \['frobnicate'\]; valid: "
                                         r"\['samples_per_pass'\]"):
        plan_sweep(load_manifests(tmp_path), "quick")


# ----- Scene parameters through the API -----
@pytest.mark.parametrize("w, h, axis", [(0, 16, "width"), (16, 0, "height"), (0, 0, "width")])
def test_zero_film_size_through_the_api(w, h, axis):
    from transport.scene import load_scene
    with pytest.raises(SceneError, match=rf"film {axis} must be >= 1 pixel, got 0"):
        load_scene(CBOX, params={"width": w, "height": h})


def test_camera_rejects_zero_size():
    from transport.camera import Camera
    with pytest.raises(ValueError, match="camera height must be a positive integer"):
        Camera(to_world=np.eye(4), x_fov=40.0, width=4, height=0)


def _edited_cbox(tmp_path, old, new) -> Path:
    text = CBOX.read_text()
    assert old in text
    p = tmp_path / "scene.xml"
    p.write_text(text.replace(old, new))
    return p


def test_nan_radiance_is_rejected_at_load(tmp_path):
    from transport.scene import load_scene
    p = _edited_cbox(tmp_path, 'value="18.387, 13.9873, 6.75357"', 'value="nan, nan, nan"')
    with pytest.raises(SceneError, match=r"emitter .* has a non-finite radiance"):
        load_scene(p, params={"width": 4, "height": 4})


@pytest.mark.parametrize("transform", ['<translate x="nan"/>', '<scale value="inf"/>'])
def test_non_finite_vertices_from_a_transform_are_rejected(tmp_path, transform):
    from transport.scene import load_scene
    old = '<shape type="cube" id="small-box">\n        <transform name="to_world">\n'
    p = _edited_cbox(tmp_path, old, old + "            " + transform + "\n")
    with pytest.raises(SceneError, match=r"shape 'small-box' has \d+ non-finite vertex "
                                         r"coordinates \(check its transform\)"):
        load_scene(p, params={"width": 4, "height": 4})


def test_zero_area_light_message_says_zero_area(tmp_path):
    from transport.scene import load_scene
    p = _edited_cbox(tmp_path, 'value="0.23 0 0 0 0 0 -1 0.99', 'value="0 0 0 0 0 0 -1 0.99')
    with pytest.raises(SceneError, match=r"no probability mass found.*zero area"):
        load_scene(p, params={"width": 4, "height": 4})


def test_black_reference_is_flagged(world, caplog):
    sd = D.write_world(world, methods=["dummy"], samples=(2,))
    (sd / "pt" / "a.json").write_text(json.dumps({"value": 0.0}))
    plan = plan_sweep(load_manifests(sd), "quick", scenes=["a"], deps=D.DEPS)
    run_sweep(plan, ResultsStore(world / "store"), jobs=1, deps=D.DEPS, progress=False)
    assert "reference of scene 'a' is black everywhere" in caplog.text


def test_undeclared_param_message_names_the_parameter():
    from transport.scene import load_scene
    with pytest.raises(SceneError, match=r"Found unused parameters:.*no_such_param"):
        load_scene(CBOX, params={"width": 4, "height": 4, "no_such_param": 3})


# ----- Out-of-range values -----
def test_out_of_range_values_are_named():
    ok = np.full((2, 2, 3), 0.5)
    assert out_of_range(ok, ok, {"smape": 0.0}) is None
    big = np.full((2, 2, 3), 1e38)
    assert "image values reach 1e+38" in out_of_range(ok, big, {"smape": 0.5})
    assert "reference values" in out_of_range(big, ok, {"smape": 0.5})
    assert "['relmse'] overflowed" in out_of_range(ok, ok, {"smape": 0.1, "relmse": math.inf})
    assert RADIANCE_LIMIT ** 2 <= np.finfo(np.float32).max


def test_huge_radiance_gives_failed_rows_not_ok(world):
    sd = D.write_world(world, methods=["dummy"], samples=(2,))
    (sd / "pt" / "a.json").write_text(json.dumps({"value": 1e38}))
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", scenes=["a"], deps=D.DEPS)
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    assert len(rows) == 3 and all(r["status"] == "failed" for r in rows)
    assert all(r["error"].startswith("out of range: image values reach") for r in rows)


# ----- A hard bound on path length; a render that cannot finish in a stated time -----
def _closed_box(tmp_path) -> Path:
    """A closed, two-sided, albedo-1 diffuse box with a point light and the camera inside,
    max_depth -1 and Russian roulette disabled: no path ends before the hard bound."""
    p = tmp_path / "closed.xml"
    p.write_text("""<scene version="3.0.0">
    <default name="width" value="2"/><default name="height" value="2"/>
    <integrator type="path"><integer name="max_depth" value="-1"/>
        <integer name="rr_depth" value="2000000000"/></integrator>
    <sensor type="perspective"><float name="fov" value="60"/>
        <transform name="to_world"><lookat origin="0, 0, 0.5" target="0, 0, 0" up="0, 1, 0"/></transform>
        <sampler type="independent"><integer name="sample_count" value="1"/></sampler>
        <film type="hdrfilm"><integer name="width" value="$width"/><integer name="height" value="$height"/>
            <rfilter type="box"/></film></sensor>
    <bsdf type="twosided" id="w"><bsdf type="diffuse"><rgb name="reflectance" value="1, 1, 1"/></bsdf></bsdf>
    <shape type="cube"><ref id="w"/></shape>
    <emitter type="point"><point name="position" x="0" y="0" z="0"/><rgb name="intensity" value="1, 1, 1"/></emitter>
</scene>""")
    return p


def test_closed_mirror_box_without_roulette_ends(tmp_path):
    """A closed, two-sided, albedo-1 diffuse box with a point light inside, the camera inside,
    max_depth -1 and Russian roulette disabled: paths end at MAX_PATH_DEPTH bounces."""
    from baselines.pt import PathTracer
    from transport.integrator import MAX_PATH_DEPTH, path_depth_bound
    from transport.scene import load_scene
    p = _closed_box(tmp_path)
    assert path_depth_bound(-1) == MAX_PATH_DEPTH == path_depth_bound(10 ** 9)
    assert path_depth_bound(7) == 7
    scene = load_scene(p)
    t0 = time.monotonic()
    res = PathTracer().render(scene, Budget(samples=1), seed=0)
    assert time.monotonic() - t0 < 120
    assert np.isfinite(res.image).all() and res.image.min() > 0
    # Every one of the 4 paths ran to the bound: one closest-hit ray per bounce.
    assert res.counters["rays"] >= 4 * MAX_PATH_DEPTH


@pytest.mark.parametrize("method", ["spec_uniform", "hero_mis"])
def test_closed_box_without_roulette_ends_in_the_spectral_core(tmp_path, monkeypatch, method):
    """The spectral loop obeys the same hard bound (lowered here so the numpy loop stays quick)."""
    import transport.integrator as I
    from harness.registry import get_method
    bound = 48
    monkeypatch.setattr(I, "MAX_PATH_DEPTH", bound)
    from transport.scene import load_scene
    res = get_method(method).make().render(load_scene(_closed_box(tmp_path)), Budget(samples=1), seed=0)
    luminance = luminance_of(res.image)  # one λ may give a negative sRGB channel
    assert np.isfinite(res.image).all() and luminance.min() > 0
    rays = res.counters.get("rays", 0)
    assert 4 * bound <= rays <= 8 * bound, rays  # camera + one ray per bounce, then the bound


def test_render_that_cannot_finish_in_its_time_limit_says_so(world):
    from transport.progressive import RenderTimeout
    scene = D.FakeScene(path="-", width=2, height=2, value=0.5, features=frozenset(),
                        content_hash="x")
    r = D.NoiseRenderer(pass_seconds=0.05)
    r.time_limit = 0.1
    with pytest.raises(RenderTimeout, match=r"did not finish its budget of 100 spp within the "
                                            r"time limit of 0\.1 s: \d+ done after"):
        r.render(scene, Budget(samples=100), seed=0)
    r.time_limit = None
    assert r.render(scene, Budget(samples=3), seed=0).samples == 3
    # In a sweep: a failed row saying so.
    sd = D.write_world(world, methods=["dummy_slow"], samples=(100,))
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", scenes=["a"], deps=D.DEPS)
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False, job_time_limit=0.2)
    assert rows and all("RenderTimeout" in r["error"] for r in rows)


def test_damaged_reference_exr_in_the_cache_is_rendered_again(tmp_path, caplog):
    """The Mitsuba reference cache (EXR + JSON): a truncated EXR, or pixels that no longer match
    the checksum in the JSON, read as missing and are rendered again."""
    from harness.references import render_reference
    kw = dict(spp=8, passes=2, params={"width": 4, "height": 4}, cache_dir=tmp_path / "refs")
    first = render_reference(CBOX, **kw)
    assert not first.cache_hit and render_reference(CBOX, **kw).cache_hit
    meta_p = first.path.with_name(first.path.name[:-len(".exr")] + ".json")
    assert "image_sha256" in json.loads(meta_p.read_text())
    _truncate(first.path)
    again = render_reference(CBOX, **kw)
    assert not again.cache_hit and "is damaged" in caplog.text
    np.testing.assert_array_equal(again.image, first.image)  # same seed, same reference
    meta = json.loads(meta_p.read_text())
    meta["image_sha256"] = "0" * 64
    meta_p.write_text(json.dumps(meta))
    caplog.clear()
    third = render_reference(CBOX, **kw)
    assert not third.cache_hit and "fails its checksum" in caplog.text
    assert render_reference(CBOX, **kw).cache_hit


# ----- Report -----
def test_report_refuses_a_missing_or_empty_store(world, capsys):
    sd = D.write_world(world)
    out = world / "results"
    rc, err = _cli(capsys, ["report", "--results", str(out)], sd, world / "does_not_exist")
    _one_line_error(rc, err, "does not exist", "--allow-empty")
    assert not out.exists()
    (world / "empty").mkdir()
    rc, err = _cli(capsys, ["report", "--results", str(out)], sd, world / "empty")
    _one_line_error(rc, err, "holds no valid row")
    _good_store(world)  # rows of profile 'quick' only
    rc, err = _cli(capsys, ["report", "--profile", "paper", "--results", str(out)], sd,
                   world / "store")
    _one_line_error(rc, err, "holds no valid row of profile 'paper'")
    assert not out.exists()
    # Told otherwise, an empty report is written, but never over an existing report.
    rc, _ = _cli(capsys, ["report", "--allow-empty", "--no-figures", "--results", str(out)], sd,
                 world / "empty")
    assert rc == 0 and (out / "README.md").is_file()
    rc, err = _cli(capsys, ["report", "--allow-empty", "--results", str(out)], sd,
                   world / "empty")
    _one_line_error(rc, err, "refusing to replace the report")


# ----- The store checks what it reads -----
def _good_store(world, methods=("dummy",)):
    sd = D.write_world(world, methods=list(methods), samples=(2,), seconds=())
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    assert len(st.rows()) == len(plan.jobs) and not st.damaged()
    return sd, st, plan


def _truncate(p: Path):
    b = p.read_bytes()
    p.write_bytes(b[: len(b) // 2])


def _damage(st: ResultsStore, how: str, key: str):
    row_p, img_p = st.rows_dir / f"{key}.json", st.images_dir / f"{key}.npz"
    if how == "missing_keys":
        row_p.write_text(json.dumps({"api_version": 1, "status": "ok"}))
    elif how == "garbage_metrics":
        r = json.loads(row_p.read_text())
        r["metrics"]["smape"] = "NaN-garbage"
        r["budget_value"] = "two"
        row_p.write_text(json.dumps(r))
    elif how == "api_version_99":
        r = json.loads(row_p.read_text())
        r["api_version"] = 99
        row_p.write_text(json.dumps(r))
    elif how == "wrong_checksum":
        r = json.loads(row_p.read_text())
        r["checksum"] = "0" * 64
        row_p.write_text(json.dumps(r))
    elif how == "broken_json":
        row_p.write_text('{"key": "abc", "status": "ok", garbage')
    elif how == "empty_row":
        row_p.write_text("")
    elif how == "truncated_image":
        _truncate(img_p)
    elif how == "missing_image":
        img_p.unlink()
    elif how == "truncated_ref":
        _truncate(st.refs_dir / f"{json.loads(row_p.read_text())['ref_key']}.npz")
        row_p.unlink()
    else:
        raise AssertionError(how)


DAMAGE = ["missing_keys", "garbage_metrics", "api_version_99", "wrong_checksum", "broken_json", "empty_row",
          "truncated_image", "missing_image", "truncated_ref"]


@pytest.mark.parametrize("how", DAMAGE)
def test_damaged_entry_is_missing_rerun_and_reported(world, capsys, caplog, how):
    sd, st, plan = _good_store(world)
    key = sorted(j.key for j in plan.jobs if j.scene == "a")[0]
    _damage(st, how, key)
    assert key not in st.keys()  # treated as missing, never trusted
    if how != "truncated_ref":
        assert [p.stem for p, _ in st.damaged()] == [key]
        with pytest.raises(StoreDamageError):
            st.load_image(key)
    # The report does not crash; it leaves the damaged row out and says so.
    out = world / "results"
    rc, err = _cli(capsys, ["report", "--results", str(out)], sd, st.root)
    assert rc == 0 and not any("Traceback" in x for x in err)
    if how != "truncated_ref":
        assert any(key in r.getMessage() and "left out of the report" in r.getMessage()
                   for r in caplog.records), caplog.text
    # A rerun repairs it: the job runs again, the reference is rendered again.
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    assert [r["key"] for r in rows] == [key] and rows[0]["status"] == "ok"
    assert st.keys() == {j.key for j in plan.jobs} and not st.damaged()
    assert st.reference_problem(rows[0]["ref_key"]) is None
    assert st.load_image(key).shape == (6, 8, 3)


def test_store_fuzz_rerun_repairs_and_report_never_crashes(world, capsys):
    """Random damage of random entries (rows, images, references), round after round: the report
    never crashes, and one rerun restores exactly the full table with every image readable."""
    sd, st, plan = _good_store(world, methods=("dummy", "dummy_better"))
    all_keys = sorted(j.key for j in plan.jobs)
    rng = np.random.default_rng(2024)
    for round_ in range(4):
        hit = rng.choice(all_keys, size=4, replace=False)
        for key in hit:
            how = DAMAGE[rng.integers(len(DAMAGE))]
            if (st.rows_dir / f"{key}.json").exists() and (
                    how not in ("truncated_image", "missing_image")
                    or (st.images_dir / f"{key}.npz").exists()):
                try:
                    _damage(st, how, key)
                except (KeyError, json.JSONDecodeError):  # already damaged differently
                    pass
        rc, err = _cli(capsys, ["report", "--no-figures", "--results", str(world / "res")], sd,
                       st.root)
        assert rc in (0, 2) and not any("Traceback" in x for x in err), err
        run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
        rows = st.rows()
        assert sorted(r["key"] for r in rows) == all_keys, round_
        assert all(r["status"] == "ok" for r in rows) and not st.damaged()
        for k in all_keys:
            assert np.isfinite(st.load_image(k)).all()
        rc, err = _cli(capsys, ["report", "--results", str(world / "res")], sd, st.root)
        assert rc == 0, err


# ----- Plugins the cores do not honour: one line naming the XML plugin, never a wrong image -----
PLUGINS = REPO / "scenes" / "pt" / "plugins"


def _variant(tmp_path, old, new, name="v.xml", src=PLUGINS / "hide_emitters.xml"):
    text = src.read_text()
    assert old in text, old
    path = tmp_path / name
    path.write_text(text.replace(old, new))
    return path


def _load_variant(tmp_path, old, new, **kw):
    """The scene :func:`_variant` writes, loaded."""
    from transport.scene import load_scene
    return load_scene(_variant(tmp_path, old, new, **kw))


def _pt(scene):
    from baselines.pt import PathTracer
    return PathTracer().render(scene, Budget(samples=1))


def _method_without_passes(name, **attrs):
    """A progressive method ``name`` (class attributes ``attrs``) that must refuse the scene before
    its first pass."""
    from transport.progressive import ProgressiveRenderer

    class Method(ProgressiveRenderer):
        def render_pass(self, *a, **k):  # pragma: no cover - never reached
            raise AssertionError
    Method.name = name
    for k, v in attrs.items():
        setattr(Method, k, v)
    return Method()


def test_unsupported_filter_and_texture_errors_name_xml_plugins(tmp_path):
    with pytest.raises(SceneError, match=r"unsupported Mitsuba plugin 'mitchell' in .*v\.xml: reconstruction "
                                         r"filters supported: \['box', 'gaussian', 'tent'\]"):
        _load_variant(tmp_path, '<rfilter type="box"/>', '<rfilter type="mitchell"/>')
    with pytest.raises(SceneError, match=r"plugin 'plastic' .*'diffuse_reflectance' is a 'checkerboard' texture; "
                                         r"only constant .* \(textures: a diffuse's reflectance, "
                                         r"a conductor's specular_reflectance\)$"):
        _load_variant(tmp_path, '<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>',
                      '<bsdf type="plastic"><texture type="checkerboard" name="diffuse_reflectance"/></bsdf>',
                      name="t.xml")


def test_direct_without_bsdf_samples_is_refused(tmp_path):
    with pytest.raises(SceneError, match="plugin 'direct' .*bsdf_samples = 0"):
        _load_variant(tmp_path, '<integrator type="path"><integer name="max_depth" value="6"/><boolean '
                      'name="hide_emitters" value="true"/></integrator>',
                      '<integrator type="direct"><integer name="bsdf_samples" value="0"/></integrator>')


def test_pt_refuses_a_medium(tmp_path):
    from transport.scene import load_scene
    p = _variant(tmp_path, '<shape type="cube" id="box">',
                 '<shape type="cube" id="box"><medium type="homogeneous" name="interior" id="fog">'
                 '<rgb name="albedo" value="0.8, 0.7, 0.6"/><float name="sigma_t" value="1.5"/></medium>')
    p.write_text(p.read_text().replace('<bsdf type="diffuse"><rgb name="reflectance" value="0.7, 0.5, 0.3"/></bsdf>',
                                       '<bsdf type="null"/>'))
    scene = load_scene(p)
    with pytest.raises(SceneError, match="method 'pt' does not render participating media \\(medium 'fog'\\)"):
        _pt(scene)


def test_rgb_methods_refuse_spectra_mitsuba_rgb_cannot_render(tmp_path):
    """An irregular spectrum lamp loads (spectral methods read it), but RGB methods refuse it."""
    scene = _load_variant(tmp_path, '<rgb name="radiance" value="12, 11, 9"/>',
                          '<spectrum type="irregular" name="radiance"><string name="wavelengths" value="400, 700"/>'
                          '<string name="values" value="10, 12"/></spectrum>')
    assert len(scene.rgb_refusals) == 1
    with pytest.raises(ValueError, match="method 'pt' renders in RGB: .*'irregular' spectrum"):
        _pt(scene)


def test_relative_spectrum_file_resolves_next_to_the_scene(tmp_path, monkeypatch):
    (tmp_path / "box.spd").write_text("400 0.5\n700 0.9\n")
    monkeypatch.chdir(REPO)
    scene = _load_variant(tmp_path, '<rgb name="reflectance" value="0.7, 0.5, 0.3"/>',
                          '<spectrum name="reflectance" filename="box.spd"/>')
    box = scene.bsdfs[[s.id for s in scene.shapes].index("box")]
    assert np.all(box.reflectance > 0.5)


def test_methods_without_filters_refuse_a_gaussian_film():
    """Methods that render box-filtered pixels refuse a gaussian film instead of ignoring it."""
    from transport.scene import load_scene
    scene = load_scene(PLUGINS / "gaussian_default.xml")
    with pytest.raises(ValueError, match="method 'box_only' renders with the box filter only, .*"
                                         "<rfilter type=\"gaussian\">"):
        _method_without_passes("box_only").render(scene, Budget(samples=1))


def test_mirrored_sphere_is_refused(tmp_path):
    with pytest.raises(SceneError, match="plugin 'sphere' .*shape 'box': a mirroring to_world"):
        _load_variant(tmp_path, '<shape type="cube" id="box">\n        <transform name="to_world">',
                      '<shape type="sphere" id="box">\n        <transform name="to_world"><scale x="-1"/>',
                      src=PLUGINS / "gaussian_default.xml")


def test_spectral_only_reflectance_and_medium_load_but_rgb_refuses(tmp_path):
    """Irregular reflectances and medium spectra load (for the spectral methods); RGB ones refuse."""
    from transport.scene import load_scene
    p = _variant(tmp_path, '<rgb name="reflectance" value="0.7, 0.5, 0.3"/>',
                 '<spectrum type="regular" name="reflectance"><float name="wavelength_min" value="400"/>'
                 '<float name="wavelength_max" value="700"/><string name="values" value="0.2, 0.8"/></spectrum>')
    p.write_text(p.read_text().replace(
        '<shape type="cube" id="box">', '<shape type="cube" id="box"><medium type="homogeneous" name="exterior" '
        'id="air"><spectrum type="irregular" name="sigma_t"><string name="wavelengths" value="400, 700"/>'
        '<string name="values" value="0.1, 0.3"/></spectrum><float name="albedo" value="0.5"/></medium>'))
    scene = load_scene(p)
    assert len(scene.rgb_refusals) == 2
    assert any("homogeneous medium 'air': parameter 'sigma_t' is a 'irregular'" in r for r in scene.rgb_refusals)
    assert any("diffuse: parameter 'reflectance' is a 'regular'" in r for r in scene.rgb_refusals)
    np.testing.assert_allclose(scene.media[0].sigma_t, 0.2, rtol=1e-3)
    with pytest.raises(ValueError, match="method 'pt' renders in RGB: .*'regular' spectrum"):
        _pt(scene)


def test_methods_without_thindielectric_refuse_it():
    """Only 'pt' renders thindielectric: the others refuse the scene rather than guess."""
    from transport.scene import load_scene
    scene = load_scene(PLUGINS / "thindielectric.xml")
    with pytest.raises(ValueError, match="method 'other' does not render the 'thindielectric' BSDF of"):
        _method_without_passes("other", pixel_filters=("box", "gaussian")).render(scene, Budget(samples=1))


def test_spot_texture_and_scaling_directional_are_refused(tmp_path):
    """A textured spot (a projector) and a directional light whose to_world scales its direction
    (Mitsuba would shade with a non-unit direction) are refused in one line naming plugin and id."""
    light = '    <shape type="rectangle" id="light">'
    with pytest.raises(SceneError, match=r"plugin 'spot' in .*v\.xml: emitter 'proj': a spatially varying "
                                         r"'texture' is not supported .*use a uniform 'intensity'"):
        _load_variant(tmp_path, light, '<emitter type="spot" id="proj"><texture type="checkerboard" name="texture"/>'
                      '</emitter>\n' + light, src=PLUGINS / "gaussian_default.xml")
    with pytest.raises(SceneError, match=r"plugin 'directional' in .*d\.xml: emitter 'sun': to_world scales the "
                                         r"direction .*<vector name=\"direction\">"):
        _load_variant(tmp_path, light, '<emitter type="directional" id="sun"><transform name="to_world"><scale '
                      'value="2"/></transform></emitter>\n' + light, name="d.xml", src=PLUGINS / "gaussian_default.xml")


@pytest.mark.parametrize("name", ["spot", "directional"])
def test_photon_planes_refuse_spot_and_directional(name):
    """pt and the spectral core render spot and directional lights; photon planes refuse them in one
    line naming the file and the light's kind."""
    from transport.quad_lights import rect_lights_of
    from transport.scene import load_scene
    from transport.spectral.view import spectral_view
    path = PLUGINS / f"{name}.xml"
    scene = load_scene(path)
    assert len(spectral_view(scene).emitter_spectra) == 1
    with pytest.raises(SceneError, match=rf"{path}: photon planes support parallelogram area lights only .*emitter 0 "
                                         rf"is a {name} light"):
        rect_lights_of(scene)


def test_spectral_methods_refuse_instances():
    """pt expands instances of shapegroups; the spectral core refuses them in one line."""
    from transport.scene import load_scene
    from transport.spectral.view import spectral_view
    path = PLUGINS / "instances.xml"
    scene = load_scene(path)
    assert [s.id for s in scene.shapes][2:6] == ["left/block", "left/ball", "right/block", "right/ball"]
    with pytest.raises(SceneError, match=rf"plugin 'instance' in {path}: shape 'left': the spectral core does not "
                                         r"expand instances of shapegroups; render the scene with an RGB method"):
        spectral_view(scene)


def test_methods_without_crop_windows_refuse_a_cropped_film(tmp_path):
    """pt renders a crop window; methods whose screen-space machinery assumes the whole film (path
    reuse, photon planes, the box-only methods) refuse it in one line instead of rendering it."""
    from transport.scene import load_scene
    p = _variant(tmp_path, '<integer name="crop_height" value="16"/>', '<integer name="crop_height" value="16"/>'
                 '<rfilter type="box"/>', src=PLUGINS / "crop.xml")
    scene = load_scene(p)
    with pytest.raises(ValueError, match=r"method 'box_only' does not render a film crop window, but .*v\.xml has "
                                         r"one \(hdrfilm crop_width.*24x16 at \(13, 11\)\): remove the crop, or use "
                                         r"method 'pt'"):
        _method_without_passes("box_only").render(scene, Budget(samples=1))
    assert _pt(scene).image.shape == (16, 24, 3)


def _envmap_variant(tmp_path, *edits):
    """scenes/pt/plugins/envmap.xml with each ``(old, new)`` of ``edits`` replaced, in ``tmp_path``
    (its map by absolute path), loaded."""
    from transport.scene import load_scene
    text = (PLUGINS / "envmap.xml").read_text().replace('value="envmap_sky.hdr"',
                                                        f'value="{PLUGINS / "envmap_sky.hdr"}"')
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "v.xml"
    path.write_text(text)
    return load_scene(path)


def test_envmap_refused_by_photon_planes(tmp_path):
    """pt, path reuse and the spectral methods render the envmap; photon planes refuse it in one
    line naming the plugin, the file, the emitter's id and what renders it."""
    from harness.registry import get_method
    from transport.quad_lights import rect_lights_of
    from transport.spectral.view import spectral_view
    import re
    # a box filter and a smooth conductor, so that the envmap is what each method refuses
    scene = _envmap_variant(tmp_path, ("</film>", '<rfilter type="box"/></film>'),
                            ('<bsdf type="roughconductor"><float name="alpha" value="0.2"/></bsdf>',
                             '<bsdf type="conductor"/>'))
    path = re.escape(str(scene.path))
    with pytest.raises(ValueError, match=rf"method 'pp_smis_jacobian_k2' does not render the 'envmap' emitter of "
                                         rf"{path} \(emitter 'sky'\): use method 'pt', or <emitter type=\"constant\">"):
        get_method("pp_smis_jacobian_k2").make().render(scene, Budget(samples=1))
    assert _pt(scene).image.mean() > 0
    for method in ("smis_exact_groups", "psf", "spec_smis", "hero_mis"):
        assert get_method(method).make().render(scene, Budget(samples=1)).image.mean() > 0
    assert spectral_view(scene).envmap is not None
    with pytest.raises(SceneError, match=rf"{path}: photon planes support parallelogram area lights only .*emitter 0 "
                                         r"is a envmap light"):
        rect_lights_of(scene)


def test_envmap_with_a_scaling_to_world_is_refused(tmp_path):
    """Mitsuba maps envmap directions by to_world without normalising them: a scaling to_world is
    refused in one line (a rotation is what the parity scene tests)."""
    with pytest.raises(SceneError, match=r"plugin 'envmap' in .*v\.xml: emitter 'sky': to_world is not a rotation "
                                         r".*use <rotate> or <lookat> only"):
        _envmap_variant(tmp_path, ('<rotate y="1" angle="40"/>', '<scale value="2"/>'))


def test_envmap_with_non_finite_texels_is_refused(tmp_path):
    """A map with a NaN texel would poison every pixel that sees or samples it: refused in one line."""
    import mitsuba as mi
    from scenes.make_envmap import sky_texels
    img = sky_texels()
    img[3, 5, 1] = np.nan
    bad = tmp_path / "nan_sky.exr"
    if not mi.variant():
        mi.set_variant("scalar_rgb")
    mi.Bitmap(img, mi.Bitmap.PixelFormat.RGB).write(str(bad))
    with pytest.raises(SceneError, match=r"v\.xml: envmap emitter 'sky': the map has non-finite texels"):
        _envmap_variant(tmp_path, (str(PLUGINS / "envmap_sky.hdr"), str(bad)))
