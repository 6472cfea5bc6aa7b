"""Tests of the benchmark harness: manifest, store, runner (local pool, Dask, resume), report, CLI.

Everything runs against the dummy world of ``tests/harness_dummy.py`` (fake scenes, a Gaussian-noise
progressive method, a constant reference), so these tests do not depend on the transport core.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

import harness_dummy as D
from harness import cli
from harness.manifest import load_manifests
from harness.runner import job_seed, plan_sweep, run_sweep
from harness.store import ResultsStore, package_source_hash
from transport.result import Budget

REPO = Path(__file__).resolve().parent.parent
TESTS = Path(__file__).resolve().parent


def _env():
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(TESTS), str(REPO), env.get("PYTHONPATH", "")])
    return env


@pytest.fixture
def world(tmp_path, monkeypatch):
    monkeypatch.setenv("PYTHONPATH", _env()["PYTHONPATH"])  # for worker processes
    return tmp_path


# ----- Store -----
def test01_store_round_trip(tmp_path):
    st = ResultsStore(tmp_path / "store")
    img = np.random.default_rng(1).random((4, 5, 3)).astype(np.float32)
    row = {"key": "k1", "status": "ok", "profile": "quick", "scene": "a", "method": "m",
           "budget_kind": "samples", "budget_value": 4.0, "seed_index": 0,
           "metrics": {"smape": 0.25}, "phase_times": {"trace": 1.5}, "counters": {"rays": 7},
           "nan": float("nan")}
    st.write(row, img)
    st.write({**row, "key": "k2", "status": "failed", "error": "boom"})
    assert st.keys() == {"k1", "k2"}
    got = st.get("k1")
    assert got["metrics"] == {"smape": 0.25} and got["has_image"] and got["nan"] is None
    np.testing.assert_array_equal(st.load_image("k1"), img)
    df = st.read()
    assert len(df) == 2
    r = df.set_index("key").loc["k1"]
    assert r["smape"] == 0.25 and r["phase_trace"] == 1.5 and r["counter_rays"] == 7
    assert len(st.read(status="ok")) == 1
    # Writing the same key again replaces the row: a job is stored once.
    st.write({**row, "metrics": {"smape": 0.5}}, img)
    assert len(st.rows()) == 2 and st.get("k1")["metrics"]["smape"] == 0.5
    assert not list((tmp_path / "store").rglob("*.tmp"))  # no temp files left behind
    # Stale rows move out of the table.
    assert st.mark_stale(["k2"]) == 1 and st.keys() == {"k1"}
    assert (tmp_path / "store" / "stale" / "k2.json").exists()
    # A row of another format version names the file.
    (st.rows_dir / "old.json").write_text(json.dumps({"key": "old", "api_version": 0}))
    with pytest.raises(ValueError, match=r"old\.json.*api_version 0"):
        st.rows()


def test02_package_hash_changes_with_source(tmp_path):
    for pkg in ("transport", "estimators", "baselines"):
        (tmp_path / pkg).mkdir()
        (tmp_path / pkg / "x.py").write_text("a = 1\n")
    h1 = package_source_hash(tmp_path)
    (tmp_path / "baselines" / "x.py").write_text("a = 2\n")
    assert package_source_hash(tmp_path) != h1


# ----- Manifest -----
def test03_manifest_loads(world):
    sd = D.write_world(world, samples=(2, 4), seconds=(0.5,))
    m = load_manifests(sd)
    assert sorted(m.scenes) == ["a", "b"]
    p = m.scene("a").profile("quick")
    assert p.resolution == (8, 6) and p.samples == (2, 4) and p.seconds == (0.5,)
    assert p.budgets() == [("samples", 2.0), ("samples", 4.0), ("seconds", 0.5)]
    assert m.scene("a").scene_params(p) == {"width": 8, "height": 6}
    assert m.scene("a").file == (sd / "pt" / "a.json").resolve()


_GOOD = ('[scene.x]\nfile = "pt/a.json"\napplication = "pt"\n'
         '[scene.x.profile.quick]\nresolution = [8, 8]\nreference_spp = 16\nsamples = [1]\n')


def _manifest_dir(tmp_path):
    """``tmp_path`` as a scenes directory holding the scene file ``_GOOD`` names."""
    (tmp_path / "pt").mkdir()
    (tmp_path / "pt" / "a.json").write_text("{}")


def _manifest_refused(tmp_path, text, match):
    """``load_manifests`` refuses a ``bad.toml`` holding ``text`` with a ``ValueError`` matching ``match``."""
    _manifest_dir(tmp_path)
    (tmp_path / "bad.toml").write_text(text)
    with pytest.raises(ValueError, match=match):
        load_manifests(tmp_path)


@pytest.mark.parametrize("text, match", [
    (_GOOD.replace('file = "pt/a.json"\n', ''), r"bad\.toml: \[scene\.x\] key 'file' is missing"),
    (_GOOD.replace('"pt/a.json"', '"pt/nope.xml"'), r"\[scene\.x\] key 'file'.*does not exist"),
    (_GOOD.replace('application = "pt"', 'application = "pr"'),
     r"\[scene\.x\] key 'application' is 'pr'; valid"),
    (_GOOD + 'colour = 3\n', r"\[scene\.x\.profile\.quick\] has unknown key\(s\) \['colour'\]"),
    (_GOOD.replace('application = "pt"\n', 'application = "pt"\nmethod = ["pt"]\n'),
     r"\[scene\.x\] has unknown key\(s\) \['method'\]"),
    (_GOOD.replace("[8, 8]", "[8]"), r"\[scene\.x\.profile\.quick\] key 'resolution' must be"),
    (_GOOD.replace("samples = [1]", "samples = [0]"),
     r"\[scene\.x\.profile\.quick\] key 'samples' must be a positive integer, got 0"),
    (_GOOD.replace("samples = [1]", "seconds = []"), r"needs at least one budget"),
    (_GOOD + "seeds = 2\n", r"key 'seeds' must be >= 3"),
    (_GOOD.replace('application = "pt"\n', 'application = "pt"\nparams = { width = 3 }\n'),
     r"key 'params\.width'.*resolution"),
    (_GOOD.replace('application = "pt"\n', 'application = "pt"\nreference = { variant = "x" }\n'),
     r"key 'reference\.variant' is 'x'"),
    (_GOOD + "[oops\n", r"bad\.toml: invalid TOML"),
])
def test04_manifest_errors_name_file_entry_key(tmp_path, text, match):
    _manifest_refused(tmp_path, text, match)


def test05_manifest_duplicate_scene_and_profiles_toml(tmp_path):
    _manifest_dir(tmp_path)
    (tmp_path / "one.toml").write_text(_GOOD)
    (tmp_path / "profiles.toml").write_text("[profile.quick]\nseeds = 4\njobs = 1\n")
    m = load_manifests(tmp_path)
    assert m.scene("x").profile("quick").seeds == 4 and m.defaults("quick")["jobs"] == 1
    (tmp_path / "two.toml").write_text(_GOOD)
    with pytest.raises(ValueError, match=r"two\.toml: \[scene\.x\]: scene name 'x' is already "
                                         r"defined in .*one\.toml"):
        load_manifests(tmp_path)
    (tmp_path / "two.toml").unlink()
    (tmp_path / "profiles.toml").write_text("[profile.quick]\nworkers = 4\n")
    with pytest.raises(ValueError, match=r"profiles\.toml: \[profile\.quick\] has unknown key"):
        load_manifests(tmp_path)


# ----- Planning -----
def test06_plan_jobs_seeds_and_keys(world):
    sd = D.write_world(world, samples=(2, 4), seconds=(0.5,))
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    # a: dummy, dummy_better; b (has a medium): + dummy_medium; 3 budgets x 3 seeds each.
    assert len(plan.jobs) == (2 + 3) * 3 * 3
    assert any("dummy_medium" in w and "'a'" in w for w in plan.warnings)
    keys = [j.key for j in plan.jobs]
    assert len(set(keys)) == len(keys)
    # One seed per (scene, method, seed index), shared by the budgets; distinct otherwise.
    seeds = {(j.scene, j.method, j.seed_index): j.seed for j in plan.jobs}
    assert len(set(seeds.values())) == len(seeds)
    assert job_seed(0, "a", "dummy", 1)[0] == seeds[("a", "dummy", 1)]
    assert job_seed(1, "a", "dummy", 1)[0] != seeds[("a", "dummy", 1)]
    again = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    assert [j.key for j in again.jobs] == keys  # deterministic
    # Another package version changes every key.
    other = plan_sweep(load_manifests(sd), "quick",
                       deps=replace(D.DEPS, package_hash=lambda: "other"))
    assert not ({j.key for j in other.jobs} & set(keys))
    # A changed scene file changes its jobs' keys only.
    (sd / "pt" / "a.json").write_text(json.dumps({"value": 0.75, "features": ["surfaces"]}))
    changed = {j.key for j in plan_sweep(load_manifests(sd), "quick", deps=D.DEPS).jobs}
    a_keys = {j.key for j in plan.jobs if j.scene == "a"}
    assert not (a_keys & changed) and ({j.key for j in plan.jobs if j.scene == "b"} <= changed)


def test07_unknown_and_inapplicable_give_clear_errors(world):
    sd = D.write_world(world)
    m = load_manifests(sd)
    with pytest.raises(ValueError, match=r"unknown scene 'nope'; valid: \['a', 'b'\]"):
        plan_sweep(m, "quick", scenes=["nope"], deps=D.DEPS)
    with pytest.raises(ValueError, match=r"unknown method 'nope'; valid"):
        plan_sweep(m, "quick", methods=["nope"], deps=D.DEPS)
    with pytest.raises(ValueError, match=r"method 'dummy_medium' does not apply to scene 'a': "
                                         r"it needs scene feature\(s\) \['medium'\]"):
        plan_sweep(m, "quick", scenes=["a"], methods=["dummy_medium"], deps=D.DEPS)
    with pytest.raises(ValueError, match=r"method 'dummy_spectral' does not apply to scene 'a': "
                                         r"it belongs to application 'spectral'"):
        plan_sweep(m, "quick", scenes=["a"], methods=["dummy_spectral"], deps=D.DEPS)
    with pytest.raises(ValueError, match=r"method 'dummy_spectral' applies to no selected scene"):
        plan_sweep(m, "quick", methods=["dummy_spectral"], deps=D.DEPS)
    with pytest.raises(ValueError, match=r"\[scene\.a\] has no profile 'paper'"):
        plan_sweep(m, "paper", scenes=["a"], deps=D.DEPS)
    # Without a scene filter a method runs where it applies.
    plan = plan_sweep(m, "quick", methods=["dummy_medium"], deps=D.DEPS)
    assert {j.scene for j in plan.jobs} == {"b"}


@pytest.mark.parametrize("argv, match", [
    (["sweep", "--scene", "nope"], "unknown scene 'nope'"),
    (["sweep", "--method", "nope"], "unknown method 'nope'"),
    (["sweep", "--scene", "a", "--method", "dummy_medium"], "does not apply to scene 'a'"),
])
def test08_cli_errors_exit_nonzero(world, capsys, argv, match):
    sd = D.write_world(world)
    rc = cli.main(argv + ["--scenes-dir", str(sd), "--store", str(world / "store"),
                          "--deps", "harness_dummy:DEPS", "-q"])
    assert rc == 2
    assert match in capsys.readouterr().err


# ----- Running -----
def test09_sweep_resumes_and_fails_as_values(world):
    sd = D.write_world(world, methods=["dummy", "dummy_fail"], samples=(2,), seconds=())
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    assert len(rows) == len(plan.jobs) == 2 * 2 * 3
    df = st.read()
    assert len(df) == len(plan.jobs)
    bad = df[df["method"] == "dummy_fail"]
    assert (bad["status"] == "failed").all()
    assert bad["error"].str.contains("RuntimeError: dummy method asked to fail").all()
    good = df[df["method"] == "dummy"]
    assert (good["status"] == "ok").all() and good["smape"].between(0, 1).all()
    # A rerun retries only the failed jobs; with --keep-failed nothing at all.
    assert len(run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)) == 6
    assert run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False, retry_failed=False) == []
    assert len(st.read()) == len(plan.jobs)


def test10_changed_scene_invalidates_its_rows(world):
    sd = D.write_world(world, methods=["dummy"], samples=(2,), seconds=())
    st = ResultsStore(world / "store")
    run_sweep(plan_sweep(load_manifests(sd), "quick", deps=D.DEPS), st, jobs=1, deps=D.DEPS,
              progress=False)
    old_b = {r["key"] for r in st.rows() if r["scene"] == "b"}
    (sd / "pt" / "a.json").write_text(json.dumps({"value": 0.75}))
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    assert {r["scene"] for r in rows} == {"a"}  # only the changed scene reran
    assert st.keys() == {j.key for j in plan.jobs} and old_b <= st.keys()
    assert len(list(st.stale_dir.glob("*.json"))) == 3


def test11_resume_after_sigkill(world):
    """A sweep killed with SIGKILL mid-run and rerun ends with every job exactly once."""
    sd = D.write_world(world, methods=["dummy_slow"], samples=(4, 6), seconds=())
    store = world / "store"
    argv = [sys.executable, "-m", "harness.cli", "sweep", "--scenes-dir", str(sd), "--store",
            str(store), "--deps", "harness_dummy:DEPS", "--jobs", "2", "--no-progress", "-q"]
    proc = subprocess.Popen(argv, cwd=REPO, env=_env(), start_new_session=True,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    rows_dir = store / "rows"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and proc.poll() is None:
        if rows_dir.is_dir() and len(list(rows_dir.glob("*.json"))) >= 3:
            break
        time.sleep(0.02)
    assert proc.poll() is None, f"sweep ended before it was killed: {proc.stderr.read()!r}"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=10)
    try:  # the pool workers of the killed sweep (our own process group)
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    before = {p.stem: json.loads(p.read_text())["finished_at"] for p in rows_dir.glob("*.json")}
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    assert 3 <= len(before) < len(plan.jobs)
    done = subprocess.run(argv, cwd=REPO, env=_env(), capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    rows = ResultsStore(store).rows()
    assert sorted(r["key"] for r in rows) == sorted(j.key for j in plan.jobs)  # each exactly once
    assert all(r["status"] == "ok" for r in rows)
    after = {r["key"]: r["finished_at"] for r in rows}
    assert all(after[k] == t for k, t in before.items())  # finished jobs were not rerun


def test12_dask_gives_the_same_table_as_the_local_pool(world):
    import distributed  # a hard dependency: missing, this test fails
    sd = D.write_world(world, methods=["dummy", "dummy_better"], samples=(2, 5), seconds=())
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    local, dask = ResultsStore(world / "local"), ResultsStore(world / "dask")
    run_sweep(plan, local, jobs=2, deps=D.DEPS, progress=False)
    with distributed.LocalCluster(n_workers=1, threads_per_worker=2, processes=False,
                                  dashboard_address=None) as cluster:
        # By address, as `cmis-bench sweep --scheduler tcp://...` does.
        run_sweep(plan, dask, scheduler=cluster.scheduler_address, deps=D.DEPS, progress=False)
    cols = ["key", "scene", "method", "budget_value", "seed_index", "seed", "samples", "passes",
            "smape", "status"]
    a = local.read()[cols].sort_values("key").reset_index(drop=True)
    b = dask.read()[cols].sort_values("key").reset_index(drop=True)
    assert len(a) == len(plan.jobs)
    assert a.equals(b)
    for k in a["key"]:
        np.testing.assert_array_equal(local.load_image(k), dask.load_image(k))


def test13_equal_time_budget_respected_within_one_pass():
    """An equal-time render stops after the first pass that ends past the budget."""
    scene = D.FakeScene(path="-", width=4, height=4, value=0.5, features=frozenset(),
                        content_hash="x")
    r = D.NoiseRenderer(pass_seconds=0.03)
    budget = 0.3
    res = r.render(scene, Budget(seconds=budget), seed=3)
    longest = max(r.pass_durations)
    # Bookkeeping after a pass (running mean, variance) is far below 10 ms on 4x4 pixels.
    assert budget <= res.wall_time <= budget + longest + 0.01, (res.wall_time, longest)
    assert res.passes == len(r.pass_durations) and res.samples == res.passes
    # Not stopping early: without the last pass the budget would not have been spent.
    assert sum(r.pass_durations[:-1]) < budget
    # Equal-sample budgets are exact.
    assert D.NoiseRenderer().render(scene, Budget(samples=7), seed=3).samples == 7


def test14_equal_time_jobs_in_a_sweep(world):
    sd = D.write_world(world, methods=["dummy_slow"], samples=(), seconds=(0.2,))
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", scenes=["a"], deps=D.DEPS)
    run_sweep(plan, st, jobs=2, deps=D.DEPS, progress=False)
    df = st.read()
    assert len(df) == 3 and (df["status"] == "ok").all()
    # Overshoot at most the longest pass (~50 ms of sleep each) plus 10 ms of bookkeeping.
    assert (df["wall_time"] >= 0.2).all()
    assert (df["wall_time"] <= 0.2 + df["counter_max_pass_seconds"] + 0.01).all(), \
        df[["wall_time", "counter_max_pass_seconds"]].values.tolist()


# ----- Report -----
def test15_report_reads_the_store(world):
    sd = D.write_world(world, methods=["dummy", "dummy_better"], samples=(2, 8), seconds=(0.1,))
    st = ResultsStore(world / "store")
    run_sweep(plan_sweep(load_manifests(sd), "quick", deps=D.DEPS), st, jobs=2, deps=D.DEPS,
              progress=False)
    before = sorted(p.name for p in st.rows_dir.iterdir())
    out = world / "results"
    (out / "fig2").mkdir(parents=True)
    (out / "fig2" / "fig2.md").write_text("# fig2\n")
    rc = cli.main(["report", "--scenes-dir", str(sd), "--store", str(st.root), "--results",
                   str(out), "-q"])
    assert rc == 0
    assert sorted(p.name for p in st.rows_dir.iterdir()) == before  # the store is only read
    for scene in ("a", "b"):
        d = out / "pt" / scene
        for f in ("table.md", "table.csv", "smape_time.png", "smape_spp.png", "grid.png"):
            assert (d / f).is_file(), d / f
    import pandas as pd
    t = pd.read_csv(out / "pt" / "a" / "table.csv")
    assert set(t["method"]) == {"dummy", "dummy_better"} and (t["seeds"] == 3).all()
    better = t[(t["method"] == "dummy_better")]
    assert (better["baseline"] == "dummy").all()
    # dummy_better has a third of dummy's noise: at equal samples (deterministic for fixed seeds;
    # equal-time sample counts depend on the machine's load) its SMAPE ratio is near 1/3.
    eq = better[better["budget_kind"] == "samples"]
    assert len(eq) == 2 and eq["ratio_to_baseline"].between(0.2, 0.5).all()
    assert better["ratio_to_baseline"].notna().all()
    assert (t[t["budget_kind"] == "seconds"]["samples_mean"] > 8).all()  # spp reached
    readme = (out / "README.md").read_text()
    assert "[a](pt/a/table.md)" in readme and "fig2/fig2.md" in readme


def test16_deadline_stops_new_jobs_and_a_rerun_finishes(world):
    sd = D.write_world(world, methods=["dummy_slow"], samples=(2, 3), seconds=())
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    st.read()  # import pandas now, not inside the timed sweep
    # In-process (jobs=1): 12 jobs of 2-3 passes x 50 ms (~1.5 s); no new job after 0.5 s.
    rows = run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False,
                     deadline=time.monotonic() + 0.5)
    assert 1 <= len(rows) < len(plan.jobs)
    # Jobs run seed by seed: what was done is a prefix of that order.
    assert max(r["seed_index"] for r in rows) <= min(
        j.seed_index for j in plan.jobs if j.key not in st.keys())
    rest = run_sweep(plan, st, jobs=2, deps=D.DEPS, progress=False)
    assert len(rows) + len(rest) == len(plan.jobs)
    assert st.keys() == {j.key for j in plan.jobs}


def test17_bench_runs_sweep_and_report(world):
    sd = D.write_world(world, methods=["dummy", "dummy_better"], samples=(2,), seconds=(0.05,))
    out = world / "results"
    rc = cli.main(["bench", "--no-fig2", "--scenes-dir", str(sd), "--store", str(world / "store"),
                   "--results", str(out), "--deps", "harness_dummy:DEPS", "--jobs", "1",
                   "--no-progress", "-q"])
    assert rc == 0
    assert len(ResultsStore(world / "store").rows()) == 2 * 2 * 2 * 3
    assert (out / "README.md").is_file() and (out / "pt" / "b" / "table.md").is_file()


def test18_missing_reference_fails_its_jobs_only(world):
    sd = D.write_world(world, methods=["dummy"], samples=(2,), seconds=(), extra_scenes=(
        '[scene.c]\nfile = "pt/c.json"\napplication = "pt"\nmethods = ["dummy"]\n'
        '[scene.c.profile.quick]\n'
        'resolution = [4, 4]\nreference_spp = 8\nsamples = [2]\n'))
    (sd / "pt" / "c.json").write_text(json.dumps({"no_reference": True}))
    st = ResultsStore(world / "store")
    plan = plan_sweep(load_manifests(sd), "quick", deps=D.DEPS)
    run_sweep(plan, st, jobs=1, deps=D.DEPS, progress=False)
    df = st.read()
    assert len(df) == len(plan.jobs) == 3 * 3
    c = df[df["scene"] == "c"]
    assert (c["status"] == "failed").all()
    assert c["error"].str.contains("the reference of scene 'c' is not available").all()
    assert c["samples"].isna().all()  # not rendered
    assert (df[df["scene"] != "c"]["status"] == "ok").all()


def test31_compile_renders_each_scene_method_pair_once_tiny(world, monkeypatch):
    """`cmis-bench compile` (make's set-up) runs one untimed pass of every scene × method pair of
    the profile at COMPILE_RESOLUTION² — once per pair however many budgets and seeds it has."""
    sd = D.write_world(world, methods=["dummy", "dummy_better"], samples=(2, 4), seconds=(0.05,))
    n = cli.COMPILE_RESOLUTION
    renders = []

    def get_method(name):
        spec = D.get_method(name)

        def factory(**opts):
            r = spec.factory(**opts)
            inner = r.render

            def render(scene, budget, seed):
                renders.append((name, Path(scene.path).name, scene.width, scene.height,
                                budget.samples))
                return inner(scene, budget, seed)
            r.render = render
            return r
        return replace(spec, factory=factory)

    monkeypatch.setattr(D, "DEPS", replace(D.DEPS, get_method=get_method))
    rc = cli.main(["compile", "--scenes-dir", str(sd), "--store", str(world / "store"),
                   "--deps", "harness_dummy:DEPS", "-q"])
    assert rc == 0
    assert sorted(renders) == sorted((m, f, n, n, 1) for m in ("dummy", "dummy_better")
                                     for f in ("a.json", "b.json"))


# ----- Applications and method metadata -----
def test32_applications_declare_their_policy_once():
    """Every manifest's application has a record; its default baseline is one of its registered
    baselines; every method's application exists; unknown settings are refused."""
    from harness import registry as R
    apps = R.applications()
    assert list(apps) == ["pt", "path_reuse", "spectral", "photon_planes"]
    assert R.APPLICATIONS == tuple(apps)
    methods = R.load_all()
    for app in apps.values():
        base = methods[app.default_baseline]
        assert base.role == "baseline" and (base.application == app.name
                                            or base.name == "pt"), app
    assert {e.application for e in load_manifests().scenes.values()} <= set(apps)
    assert apps["photon_planes"].budget_unit == "planes"
    with pytest.raises(ValueError, match=r"unknown budget_unit 'rays'; valid: \['spp', 'planes'\]"):
        R.register_application(R.Application(name="x", title="X", order=9, default_baseline="pt",
                                             budget_unit="rays"))
    with pytest.raises(ValueError, match="no reference plugin 'nope'; valid: \\['dispersive'\\]"):
        apps["spectral"].reference_hook("nope")


def test33_method_name_and_biased_have_one_source():
    """The registry names every renderer it makes, each renderer class's ``biased`` agrees with
    the registration (negative twin: a disagreeing registration is refused by make()), and
    competitors count samples in their application's budget unit."""
    from harness.registry import applications, load_all
    apps = applications()
    for name, spec in load_all().items():
        r = spec.make()
        assert r.name == name and bool(r.biased) == spec.biased, name
        # Every competitor counts its samples in its application's unit (the cross-check may not).
        if spec.role != "reference":
            assert r.sample_unit == apps[spec.application].budget_unit, name
    wrong = replace(D.get_method("dummy"), biased=True)
    with pytest.raises(ValueError, match="registered with biased=True but NoiseRenderer.biased is "
                                         "False"):
        wrong.make()


def test34_dispersive_scenes_choose_their_reference_plugin():
    """A scene with Cauchy dispersion names the spectral 'dispersive' reference plugin in its
    manifest, and only such scenes do (the runner reads the manifest, never the XML); an unknown
    plugin is a manifest error naming the valid ones."""
    from harness.spectral_refs import is_dispersive_scene
    for e in load_manifests().scenes.values():
        dispersive = e.file.suffix == ".xml" and is_dispersive_scene(e.file)
        assert (e.reference.get("plugin") == "dispersive") == dispersive, e.name


def test35_unknown_reference_plugin_is_a_manifest_error(tmp_path):
    sd = tmp_path / "scenes"
    (sd / "pt").mkdir(parents=True)
    (sd / "pt" / "a.json").write_text("{}")
    (sd / "pt.toml").write_text('[scene.x]\nfile = "pt/a.json"\napplication = "pt"\n'
                                'reference = { plugin = "dispersive" }\n'
                                '[scene.x.profile.quick]\nresolution = [4, 4]\n'
                                'reference_spp = 8\nsamples = [1]\n')
    with pytest.raises(ValueError, match=r"\[scene\.x\] key 'reference\.plugin'.*application 'pt' "
                                         r"has no reference plugin 'dispersive'; valid: \[\]"):
        load_manifests(sd)


def _rows(app, methods):
    """Store-like rows of one scene: ``methods`` = [(name, role, baseline_of, unit, smape)]."""
    import pandas as pd
    rows = []
    for name, role, base, unit, smape in methods:
        for seed in range(3):
            rows.append(dict(method=name, role=role, biased=False, baseline_of=base,
                             application=app, status="ok", budget_kind="samples",
                             budget_value=1024.0, smape=smape * (1 + 0.01 * seed),
                             samples=16 if unit == "spp" else 1024, wall_time=1.0,
                             time_per_sample=1e-3, smape_chroma=0.1, sample_unit=unit))
    return pd.DataFrame(rows)


def test36_report_ratios_and_units_follow_the_application():
    """Photon planes: ratios against pp_analytic, none for the brute-force cross-check; the table
    states planes, and the brute force's spp cells say spp. Spectral: the strongest baseline."""
    from harness.report import _markdown_table, summarise
    s = summarise(_rows("photon_planes", [("pp_analytic", "baseline", None, "planes", 0.05),
                                          ("pp_ualpha", "baseline", None, "planes", 0.07),
                                          ("pp_smis_all_k4", "ours", "pp_analytic", "planes", 0.04),
                                          ("ss_bruteforce", "reference", None, "spp", 0.06)]))
    by = s.set_index("method")
    assert by.loc["pp_ualpha", "baseline"] == "pp_analytic"
    assert by.loc["pp_smis_all_k4", "baseline"] == "pp_analytic"
    assert not isinstance(by.loc["ss_bruteforce", "baseline"], str)
    assert np.isnan(by.loc["ss_bruteforce", "ratio_to_baseline"])
    md = _markdown_table(s, "t")
    assert "samples (planes)" in md and "ms/plane" in md
    bf = next(line for line in md.splitlines() if "ss_bruteforce" in line)
    assert "| – |" in bf and "16 spp" in bf and "ms/spp" in bf
    s = summarise(_rows("spectral", [("hero_mis", "baseline", None, "spp", 0.2),
                                     ("spec_is", "baseline", None, "spp", 0.1),
                                     ("spec_smis", "ours", "hero_mis", "spp", 0.05)]))
    assert set(s["baseline"]) == {"spec_is"}


def _tail_store(root, *, flags):
    """A synthetic store of one scene of application "pt": methods "a" and "b", 3 seeds at 64
    samples; ``flags[method]`` = the seeds' ``heavy_tail`` counters (None: not recorded)."""
    st = ResultsStore(root)
    for method, seeds in flags.items():
        for seed, flag in enumerate(seeds):
            counters = {"camera_rays_per_pixel": 1.0}
            if flag is not None:
                counters["heavy_tail"] = float(flag)
            st.write({"key": f"{method}-{seed}", "status": "ok", "profile": "quick", "scene": "s",
                      "application": "pt", "method": method, "role": "baseline", "biased": False,
                      "baseline_of": None, "budget_kind": "samples", "budget_value": 64.0,
                      "seed_index": seed, "samples": 64, "wall_time": 1.0, "time_per_sample": 1e-3,
                      "sample_unit": "spp", "metrics": {"smape": 0.1 + 0.01 * seed},
                      "counters": counters})
    return st


def test37_tables_flag_heavy_tails_from_any_application(tmp_path):
    """Rows carrying a ``heavy_tail`` counter (here application "pt": nothing photon-plane
    specific) get the share of flagged seeds per cell, a ⚠ where any seed is flagged, the legend,
    and the camera rays per pixel; the negative twins: a cell whose seeds are all unflagged shows
    "0/3" and no mark, and rows without the counter get no column and no legend."""
    from harness.report import HEAVY_TAIL_LEGEND, write_reports
    st = _tail_store(tmp_path / "store", flags={"a": [0, 1, 0], "b": [0, 0, 0]})
    write_reports(st, tmp_path / "results", figures=False)
    md = (tmp_path / "results" / "pt" / "s" / "table.md").read_text()
    head = next(line for line in md.splitlines() if line.startswith("| budget"))
    assert "camera rays / pixel" in head and head.rstrip().endswith("heavy tail |")
    row_a = next(line for line in md.splitlines() if "| a |" in line)
    row_b = next(line for line in md.splitlines() if "| b |" in line)
    assert row_a.rstrip().endswith("| ⚠ 1/3 (33 %) |")
    assert row_b.rstrip().endswith("| 0/3 |") and "⚠" not in row_b
    assert HEAVY_TAIL_LEGEND in md and "min(1 − 1/log10 n, 0.7)" in md and "50 %" in md
    index = (tmp_path / "results" / "README.md").read_text()
    assert "| 3 (⚠ 1/3 (33 %) heavy tail) |" in index and HEAVY_TAIL_LEGEND in index
    assert next(line for line in index.splitlines() if "| b |" in line).rstrip().endswith("| 3 |")
    csv = (tmp_path / "results" / "pt" / "s" / "table.csv").read_text().splitlines()
    assert "heavy_tail_share" in csv[0] and "camera_rays_per_pixel_mean" in csv[0]
    # Negative twin: no heavy_tail counter in the rows, no column, no legend, no mark.
    st = _tail_store(tmp_path / "store2", flags={"a": [None] * 3, "b": [None] * 3})
    write_reports(st, tmp_path / "results2", figures=False)
    md = (tmp_path / "results2" / "pt" / "s" / "table.md").read_text()
    assert "heavy tail" not in md and "⚠" not in md and HEAVY_TAIL_LEGEND not in md
    assert "⚠" not in (tmp_path / "results2" / "README.md").read_text()
    assert "camera rays / pixel" in md
