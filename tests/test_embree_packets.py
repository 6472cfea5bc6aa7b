"""Embree's packet occlusion from kernels (``transport.embree_packets``) against embreex."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from transport.rays import Tracer

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def _box_with_slats():
    """A closed box with thin slats inside: many rays blocked, many grazing the slats' edges."""
    v, f = [], []

    def quad(p, a, b):
        i = len(v)
        v.extend([p, p + a, p + a + b, p + b])
        f.extend([[i, i + 1, i + 2], [i, i + 2, i + 3]])

    o = np.zeros(3)
    ex, ey, ez = np.eye(3)
    for axis in range(3):
        e = np.eye(3)
        a, b = e[(axis + 1) % 3], e[(axis + 2) % 3]
        quad(o, a, b)
        quad(o + e[axis], b, a)
    for s in np.linspace(0.1, 0.9, 9):
        quad(np.array([0.05, s, 0.2]), 0.9 * ex, 0.6 * ez + 0.01 * ey)
    return np.asarray(v, float), np.asarray(f, int)


def _rays(rng, n):
    o = rng.uniform(0.02, 0.98, (n, 3))
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1)[:, None]
    tmax = rng.uniform(0.0, 1.5, n)
    tmax[::17] = 0.0                                            # empty segments
    tmax[::29] = np.inf                                         # unbounded (clamped as Tracer does)
    return o, d, tmax


def _embreex(tr, o32, d32, far32):
    """The reference: embreex's own single-ray query on the same float32 rays."""
    return tr._scene.run(o32, d32, dists=far32.copy(), query="OCCLUDED") >= 0


def _as_tracer_passes(o, d, tmax):
    """The float32 rays ``Tracer.occluded`` hands to embreex."""
    from transport.rays import _MISS_T
    return (o.astype(np.float32), d.astype(np.float32),
            np.minimum(tmax, _MISS_T / 10).astype(np.float32))


@pytest.mark.parametrize("n, threads", [(1, 1), (7, 1), (8, 1), (9, 1), (4099, 1), (70001, 2)])
def test_packet_occlusion_equals_embreex(n, threads):
    """Same float32 rays, same answers, including partial packets (n not a multiple of 8) and
    batches the Tracer splits over its threads."""
    rng = np.random.default_rng(n)
    v, f = _box_with_slats()
    tr = Tracer(v, f, threads=threads)
    assert tr.packets is not None
    o, d, tmax = _rays(rng, n)
    ref = _embreex(tr, *_as_tracer_passes(o, d, tmax))
    np.testing.assert_array_equal(tr.packets.occluded(*_as_tracer_passes(o, d, tmax)), ref)
    np.testing.assert_array_equal(tr.occluded(o, d, tmax), ref)          # Tracer's own (packet) path
    raw = tr.occluded_raw(*_as_tracer_passes(o, d, tmax))
    assert raw.dtype == np.int32 and set(np.unique(raw)) <= {0, -1}
    np.testing.assert_array_equal(raw >= 0, ref)
    if n > 1000:
        assert 0.2 < ref.mean() < 0.9                          # both outcomes well represented


def test_packet_occlusion_on_scene_segments():
    """Shadow segments between surface points of a real scene (as path reuse traces them)."""
    from transport.scene import load_scene
    sc = load_scene(SCENES / "path_reuse" / "pr_slats.xml", params={"width": "24", "height": "24"})
    tr = sc.tracer
    rng = np.random.default_rng(5)
    tri = rng.integers(0, len(sc.faces), (2, 6000))
    u = rng.random((2, 6000, 2))
    u = np.where(u.sum(-1, keepdims=True) > 1, 1 - u, u)
    V = np.asarray(sc.vertices)[np.asarray(sc.faces)]           # (F, 3, 3)
    pts = V[tri, 0] + u[..., :1] * (V[tri, 1] - V[tri, 0]) + u[..., 1:] * (V[tri, 2] - V[tri, 0])
    ng = np.cross(V[tri, 1] - V[tri, 0], V[tri, 2] - V[tri, 0])
    ng /= np.linalg.norm(ng, axis=-1, keepdims=True)
    p, q = pts
    # occluded_between's rays, traced by embreex and by packets
    from transport.rays import SHADOW_EPSILON, spawn_offset
    dd = q - p
    p2, q2 = spawn_offset(p, ng[0], dd), spawn_offset(q, ng[1], -dd)
    e = q2 - p2
    dist = np.sqrt((e * e).sum(1))
    rays = _as_tracer_passes(p2, e / np.where(dist > 0, dist, 1)[:, None], dist * (1 - SHADOW_EPSILON))
    ref = _embreex(tr, *rays)
    np.testing.assert_array_equal(tr.packets.occluded(*rays), ref)
    np.testing.assert_array_equal(tr.occluded_between(p, ng[0], q, ng[1]), ref)
    assert 0.05 < ref.mean() < 0.95


def test_packets_can_be_switched_off(monkeypatch):
    """``CMIS_EMBREE_PACKETS=0`` (and an empty scene) leave the embreex path."""
    rng = np.random.default_rng(0)
    v, f = _box_with_slats()
    monkeypatch.setenv("CMIS_EMBREE_PACKETS", "0")
    assert Tracer(v, f, threads=1).packets is None
    monkeypatch.delenv("CMIS_EMBREE_PACKETS")
    assert Tracer(np.zeros((0, 3)), np.zeros((0, 3), int), threads=1).packets is None
    assert Tracer(v, f, threads=1).packets is not None
