"""A dummy world for the harness tests: fake scenes, a tiny progressive method, a fake reference.

Importable by worker processes (pool and Dask) because every function is module level; the tests
put ``tests/`` on ``PYTHONPATH`` for subprocesses. A "scene file" is a small JSON file::

    {"width": ..., "height": ... (overridden by params), "features": ["surfaces", ...], "value": 0.5}
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from harness.registry import MethodSpec
from harness.runner import Deps
from transport.progressive import ProgressiveRenderer


@dataclass
class FakeScene:
    path: str
    width: int
    height: int
    value: float
    features: frozenset
    content_hash: str


def load_scene(path: str, params: dict) -> FakeScene:
    raw = Path(path).read_bytes()
    d = json.loads(raw)
    w = int(params.get("width", d.get("width", 8)))
    h = int(params.get("height", d.get("height", 8)))
    ch = hashlib.sha256(raw + json.dumps(params, sort_keys=True).encode()).hexdigest()
    return FakeScene(path=path, width=w, height=h, value=float(d.get("value", 0.5)),
                     features=frozenset(d.get("features", ["surfaces"])), content_hash=ch)


def get_reference(entry, profile, params):
    if json.loads(Path(entry.file).read_text()).get("no_reference"):
        raise RuntimeError("this dummy scene has no reference")
    scene = load_scene(str(entry.file), params)
    img = np.full((scene.height, scene.width, 3), scene.value, np.float32)
    return img, np.zeros_like(img), {"spp": profile.reference_spp, "variant": "fake"}


class NoiseRenderer(ProgressiveRenderer):
    """Reference value plus zero-mean Gaussian noise of std ``sigma`` per sample; unbiased.

    ``pass_seconds`` sleeps in each pass (to make passes take time); ``fail`` raises.
    """

    name = "dummy"
    version = "1"

    def __init__(self, *, sigma: float = 0.3, pass_seconds: float = 0.0, fail: bool = False,
                 samples_per_pass: int = 1):
        super().__init__(samples_per_pass=samples_per_pass)
        self.sigma, self.pass_seconds, self.fail = sigma, pass_seconds, fail
        self.pass_durations: list[float] = []

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        t0 = time.perf_counter()
        if self.fail:
            raise RuntimeError("dummy method asked to fail")
        rng = np.random.default_rng(rng_seed)
        with timer("trace"):
            noise = rng.standard_normal((scene.height, scene.width, 3)) * (self.sigma / np.sqrt(samples))
            if self.pass_seconds:
                time.sleep(self.pass_seconds)
        counters["rays"] += scene.width * scene.height * samples
        self.pass_durations.append(time.perf_counter() - t0)
        counters["max_pass_seconds"] = max(self.pass_durations)
        return scene.value + noise


def _factory(**opts):
    return NoiseRenderer(**opts)


METHODS = {
    "dummy": MethodSpec(name="dummy", application="pt", factory=_factory, role="baseline",
                        description="noise around the reference"),
    "dummy_better": MethodSpec(name="dummy_better", application="pt", factory=_factory,
                               role="ours", baseline_of="dummy", options={"sigma": 0.1},
                               description="less noise"),
    "dummy_slow": MethodSpec(name="dummy_slow", application="pt", factory=_factory,
                             role="baseline", options={"pass_seconds": 0.05}),
    "dummy_fail": MethodSpec(name="dummy_fail", application="pt", factory=_factory,
                             options={"fail": True}),
    "dummy_medium": MethodSpec(name="dummy_medium", application="pt", factory=_factory,
                               requires=frozenset({"medium"})),
    "dummy_spectral": MethodSpec(name="dummy_spectral", application="spectral", factory=_factory),
}


def get_method(name: str) -> MethodSpec:
    try:
        return METHODS[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; valid: {sorted(METHODS)}") from None


def methods_for(application: str):
    return [m for m in METHODS.values() if m.application == application
            and m.name not in ("dummy_slow", "dummy_fail")]


def package_hash() -> str:
    """Fixed: the dummy world does not depend on the (concurrently edited) package source."""
    return "dummy-package"


DEPS = Deps(load_scene=load_scene, get_reference=get_reference, get_method=get_method,
            methods_for=methods_for, package_hash=package_hash)


def write_world(root: Path, *, methods=None, samples=(2, 4), seconds=(), seeds=3,
                resolution=(8, 6), extra_scenes: str = "") -> Path:
    """Write ``root/scenes`` with one dummy manifest and two scene files; returns scenes_dir."""
    sd = root / "scenes"
    (sd / "pt").mkdir(parents=True, exist_ok=True)
    (sd / "pt" / "a.json").write_text(json.dumps({"value": 0.5, "features": ["surfaces"]}))
    (sd / "pt" / "b.json").write_text(json.dumps({"value": 0.25,
                                                  "features": ["surfaces", "medium"]}))
    mlist = "" if methods is None else f"methods = {json.dumps(list(methods))}\n"
    prof = (f"resolution = {list(resolution)}\nreference_spp = 64\n"
            f"samples = {list(samples)}\nseconds = {list(seconds)}\nseeds = {seeds}\n")
    (sd / "dummy.toml").write_text(
        f'[scene.a]\nfile = "pt/a.json"\napplication = "pt"\n{mlist}\n'
        f'[scene.a.profile.quick]\n{prof}\n'
        f'[scene.b]\nfile = "pt/b.json"\napplication = "pt"\n{mlist}\n'
        f'[scene.b.profile.quick]\n{prof}\n' + extra_scenes)
    return sd
