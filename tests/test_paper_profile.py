"""The paper profile's scenes and settings, and the planned reference time the dry run prints.

Cheap checks only (no render): the generated meshes are deterministic and large, the manifest's
``paper`` entries meet the reproduction's settings, and the reference-time estimate scales with
spp × pixels from a cached reference's pass time (and counts a shared reference once)."""
from __future__ import annotations

import hashlib
import json
from pathlib import Path
from types import SimpleNamespace

import pytest

from harness.manifest import load_manifests
from harness.runner import estimate_reference_seconds

SCENES = Path(__file__).resolve().parent.parent / "scenes"


def _generator():
    from scenes import make_paper_scenes
    return make_paper_scenes


def _ply_faces(path: Path) -> int:
    with open(path, "rb") as f:
        for line in f:
            if line.startswith(b"element face"):
                return int(line.split()[2])
    raise AssertionError(f"{path} has no face element")


def test_meshes_are_deterministic_and_paper_scale(tmp_path):
    gen = _generator()
    a, b = tmp_path / "a", tmp_path / "b"
    gen.ensure_meshes(a)
    gen.ensure_meshes(b)
    for p in sorted(a.glob("*.ply")):
        assert hashlib.sha256(p.read_bytes()).digest() == hashlib.sha256((b / p.name).read_bytes()).digest()
    assert gen.ensure_meshes(a) == []                     # current meshes are not rewritten
    reuse = _ply_faces(a / "floor.ply") + 2 * _ply_faces(a / "blob_a.ply")
    assert reuse >= 500_000


def test_committed_xml_and_manifest_match_the_generator():
    gen = _generator()
    for name, make in gen.SCENES.items():
        assert (SCENES / "paper" / name).read_text() == make(), name
    assert (SCENES / "paper.toml").read_text() == gen.manifest_text()


def test_paper_profile_settings():
    m = load_manifests(SCENES)
    entries = m.select("paper")
    assert {e.name for e in entries} == {"paper_reuse_room", "paper_spectral_room",
                                         "paper_pp_fig11_1spp", "paper_pp_fig11_passes"}
    for e in entries:
        p = e.profile("paper")
        assert p.resolution == (256, 256) and p.seeds >= 3
        assert all(5 <= s <= 60 for s in p.seconds)
        planes_per_spp = 64 if e.application == "photon_planes" else 1
        assert p.reference_spp >= 16 * max(p.samples) / planes_per_spp, e.name
    one_spp = m.scene("paper_pp_fig11_1spp")
    assert one_spp.profile("paper").samples == (40960,)
    assert all(o["samples_per_pass"] == 40960 for o in one_spp.method_options.values())
    assert m.defaults("paper")["time_limit_minutes"] == 120


def _run(tmp_path, name: str, spp: int, res: int, ref_key: str):
    f = tmp_path / f"{name}.xml"
    f.write_text("<scene/>")
    return SimpleNamespace(methods=["m"], ref_key=ref_key, entry=SimpleNamespace(file=f),
                           settings=SimpleNamespace(resolution=(res, res), reference_spp=spp))


class _Store:
    def reference_problem(self, key):
        return "missing"


def test_reference_estimate_from_cached_pass_times(tmp_path):
    cache = tmp_path / "refs"
    cache.mkdir()
    a = _run(tmp_path, "a", 1024, 64, "ka")
    # A cached 32² reference of 64 spp in 8 passes, 1e-6 s per sample and pixel (passes of 0.008192 s).
    (cache / "a.json").write_text(json.dumps({"scene": str(a.entry.file), "resolution": [32, 32], "spp": 64,
                                              "passes": 8, "pass_times": [0.008192 * 1.5, 0.008192]}))
    b = _run(tmp_path, "b", 16, 8, "kb")
    plan = SimpleNamespace(scene_runs=[a, a, b])            # a's reference shared by two entries
    est = estimate_reference_seconds(plan, _Store(), cache_dir=cache)
    assert est["reference_s"] == pytest.approx(1e-6 * 1024 * 64 * 64)
    assert est["unknown_references"] == 1
