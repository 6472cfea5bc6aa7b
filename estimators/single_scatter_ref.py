"""Brute-force single scattering: the independent cross-check of the photon planes.

Along each jittered camera ray (up to its first surface) one distance ``s`` is drawn from the
free-flight distribution truncated to the segment; at ``x = o + s ω_e`` the light is sampled by
two techniques combined with the balance heuristic (eq. 5):

* **light sampling** — a light chosen uniformly, a uniform point ``y`` on it; solid-angle pdf
  ``p_L = (1/N_L) r² / (A cos θ_y)``;
* **phase sampling** — a direction from the phase function (pdf ``ρ``); the nearest light it
  crosses (analytic ray/rectangle test), visible if the scene's tracer finds nothing closer.

Each technique's sample ``(s, ω)`` hitting light point ``y`` at distance ``r`` contributes

    L_e σ_s ρ T(s) T(r) V / (p(s) (p_L + ρ))

(the balance heuristic turns ``w_t f / p_t`` into ``f / Σ_t p_t``); the sum of the two is one
sample's estimate. It stays bounded near the light, where light sampling alone has infinite
variance. It shares with the photon planes the scene's camera and tracer, the light detection of
``transport.quad_lights`` and the phase function and free-flight helpers of ``transport.media``;
the Mitsuba references (``tests/test_photon_planes.py``) check those independently.

:class:`BruteForceSingleScatter` (``"ss_bruteforce"``): its budget unit is samples (camera rays)
per pixel; ``samples_per_pass`` (default 16) camera rays per pixel per pass.
"""
from __future__ import annotations

import numpy as np

from transport.media import (phase_eval, sample_hg, sample_truncated_exponential, sampling_coefficient,
                             truncated_exponential_pdf)
from transport.progressive import ProgressiveRenderer
from transport.quad_lights import PERPENDICULAR_TOL, check_single_scatter_scene, rect_lights_of

__all__ = ["BruteForceSingleScatter", "ray_rect_lights"]


def ray_rect_lights(o: np.ndarray, d: np.ndarray, origin: np.ndarray, u: np.ndarray, v: np.ndarray,
                    ul: np.ndarray, vl: np.ndarray, n: np.ndarray):
    """Nearest front-facing rectangle (or parallelogram) light along each ray.

    ``u``, ``v`` give the light coordinates of a point ``p`` of the light's plane as
    ``((p − o)·u, (p − o)·v)``: the unit edges of a rectangle, the dual basis of the edges of a
    parallelogram. Returns ``(t, light)`` with ``t = inf`` and ``light = -1`` where the ray meets none; a light
    counts only from its front side (``d · n < 0``), as Mitsuba's one-sided area emitter.
    """
    m = len(o)
    best_t = np.full(m, np.inf)
    best = np.full(m, -1, np.int64)
    for j in range(len(ul)):  # a handful of lights: loop over lights, vectorised over rays
        dn = d @ n[j]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = ((origin[j] - o) @ n[j]) / dn
        p = o + d * np.where(np.isfinite(t), t, 0.0)[:, None] - origin[j]
        a, b = p @ u[j], p @ v[j]
        ok = (dn < 0) & (t > 0) & (a >= 0) & (a <= ul[j]) & (b >= 0) & (b <= vl[j]) & (t < best_t)
        best_t = np.where(ok, t, best_t)
        best = np.where(ok, j, best)
    return best_t, best


def _box_exit(o: np.ndarray, d: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """Distance along ``o + t d`` to where the ray leaves the box ``[lo, hi]`` (0 if outside)."""
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo[None, :] - o) / d
        t2 = (hi[None, :] - o) / d
    far = np.where(np.isnan(t1) | np.isnan(t2), np.inf, np.maximum(t1, t2))
    return np.maximum(far.min(axis=1), 0.0)


class BruteForceSingleScatter(ProgressiveRenderer):
    """Single scattering by distance sampling along camera rays plus MIS light/phase sampling.

    Parameters
    ----------
    samples_per_pass : int
        Camera rays per pixel per pass (default 16).
    samples_scale : float
        An equal-sample budget of ``n`` is rendered as ``max(1, round(n · samples_scale))`` samples
        per pixel (default 1). The harness registers it with ``1/64`` so that the photon-plane
        manifests' budgets, which count planes, give this cross-check a comparable cost; the
        result's ``samples`` is in spp.

    Notes
    -----
    Supports parallelogram area lights (a ``rectangle`` or a mesh forming one) and one homogeneous
    medium around the camera (isotropic or HG phase); surfaces only occlude; the scene must mean
    single scattering in Mitsuba (``transport.quad_lights.check_single_scatter_scene``). Rays that
    hit nothing end where they leave the scene's bounding box (the photon planes' convention).
    """

    name = "ss_bruteforce"
    sample_unit = "spp"

    def __init__(self, *, samples_per_pass: int = 16, samples_scale: float = 1.0, **options):
        if not (samples_scale > 0 and np.isfinite(samples_scale)):
            raise ValueError(f'"samples_scale" must be positive and finite, got {samples_scale!r}')
        super().__init__(samples_per_pass=samples_per_pass, **options)
        self.samples_scale = float(samples_scale)

    def render(self, scene, budget, seed=0, progress=None):
        from transport.result import Budget
        if budget.samples is not None and self.samples_scale != 1.0:
            budget = Budget(samples=max(1, int(round(budget.samples * self.samples_scale))))
        return super().render(scene, budget, seed, progress)

    def prepare(self, scene, seed, timer):
        check_single_scatter_scene(scene, "ss_bruteforce")
        L = rect_lights_of(scene, "ss_bruteforce")
        med = scene.media[scene.camera.medium]
        pts = np.concatenate([np.asarray(scene.vertices64, np.float64), scene.camera.origin[None, :]])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        pad = 1e-4 * max(float(np.max(hi - lo)), 1e-6)
        u = np.array([r.u / np.linalg.norm(r.u) for r in L])
        v = np.array([r.v / np.linalg.norm(r.v) for r in L])
        n = np.cross(u, v)
        sin = np.linalg.norm(n, axis=1)
        # A parallelogram (not a rectangle): unit normal, the dual basis for its light coordinates.
        skew = np.abs(np.einsum("ij,ij->i", u, v)) > PERPENDICULAR_TOL
        n[skew] /= sin[skew, None]
        u_co, v_co = u.copy(), v.copy()
        u_co[skew] = np.cross(v[skew], n[skew]) / sin[skew, None]
        v_co[skew] = np.cross(n[skew], u[skew]) / sin[skew, None]
        return dict(
            med=med, sigma_t=np.asarray(med.sigma_t, np.float64), sigma_s=np.asarray(med.sigma_s, np.float64),
            origin=np.array([r.origin for r in L], np.float64), u=u, v=v, n=n, u_co=u_co, v_co=v_co,
            sin=np.where(skew, sin, 1.0),
            ul=np.array([r.u_len for r in L], np.float64), vl=np.array([r.v_len for r in L], np.float64),
            Le=np.array([np.broadcast_to(r.radiance, (3,)) for r in L], np.float64),
            lo=lo - pad, hi=hi + pad)

    def render_pass(self, scene, st, pass_index, samples, rng_seed, timer, counters):
        cam = scene.camera
        W, H = cam.width, cam.height
        P = W * H
        rng = np.random.default_rng(rng_seed)
        acc = np.zeros((P, 3))
        sig_t, sig_s = st["sigma_t"], st["sigma_s"]
        sbar = sampling_coefficient(sig_t)
        nL = len(st["ul"])
        area = st["ul"] * st["vl"] * st["sin"]
        for _ in range(int(samples)):
            # ----- Camera ray up to the first surface -----
            with timer("camera"):
                iy, ix = np.divmod(np.arange(P), W)
                o, d, tmax = cam.generate_rays(ix + rng.random(P), iy + rng.random(P))
                hit = scene.tracer.intersect(o, d, tmax)
                tfar = np.minimum(np.minimum(hit.t, tmax), _box_exit(o, d, st["lo"], st["hi"]))
            # ----- Distance sampling along the segment -----
            with timer("shade"):
                ok = tfar > 0
                tf = np.where(ok, tfar, 1.0)
                s = sample_truncated_exponential(sbar, rng.random(P), tf)
                p_s = truncated_exponential_pdf(sbar, s, tf)
                x = o + d * s[:, None]
                base = np.exp(-sig_t[None, :] * s[:, None]) * sig_s[None, :] / np.where(p_s > 0, p_s, 1.0)[:, None]
                base[~ok | (p_s <= 0)] = 0.0
            # ----- Light sampling -----
            with timer("light"):
                j = rng.integers(0, nL, P)
                xi = rng.random((P, 2))
                y = st["origin"][j] + st["u"][j] * (xi[:, 0] * st["ul"][j])[:, None] \
                    + st["v"][j] * (xi[:, 1] * st["vl"][j])[:, None]
                w = y - x
                r = np.sqrt(np.einsum("ij,ij->i", w, w))
                wi = w / np.where(r > 0, r, 1.0)[:, None]
                cos_y = -np.einsum("ij,ij->i", wi, st["n"][j])
                live = ok & (cos_y > 0) & (r > 0)
                occ = np.ones(P, bool)
                if live.any():
                    occ[live] = scene.tracer.occluded_between(x[live], None, y[live], st["n"][j][live])
                live &= ~occ
                rho = phase_eval(st["med"], np.einsum("ij,ij->i", d, wi))
                pL = np.where(live, r * r / np.where(live, nL * area[j] * cos_y, 1.0), 0.0)
                val = st["Le"][j] * np.exp(-sig_t[None, :] * r[:, None]) * (
                    np.where(live, rho / np.where(live, pL + rho, 1.0), 0.0))[:, None]
                acc += base * val
            # ----- Phase sampling -----
            with timer("phase"):
                g = float(getattr(st["med"], "g", 0.0))
                wo = sample_hg(d, g if getattr(st["med"], "phase", "isotropic") == "hg" else 0.0,
                               rng.random((P, 2)))
                tl, jl = ray_rect_lights(x, wo, st["origin"], st["u_co"], st["v_co"], st["ul"], st["vl"], st["n"])
                live = ok & (jl >= 0)
                jj = np.where(live, jl, 0)
                yl = x + wo * np.where(live, tl, 0.0)[:, None]
                occ = np.ones(P, bool)
                if live.any():
                    occ[live] = scene.tracer.occluded_between(x[live], None, yl[live], st["n"][jj][live])
                live &= ~occ
                cos_y = -np.einsum("ij,ij->i", wo, st["n"][jj])
                rho = phase_eval(st["med"], np.einsum("ij,ij->i", d, wo))
                pL = np.where(live, tl * tl / np.where(live, nL * area[jj] * cos_y, 1.0), 0.0)
                val = st["Le"][jj] * np.exp(-sig_t[None, :] * np.where(live, tl, 0.0)[:, None]) * (
                    np.where(live, rho / np.where(live, pL + rho, 1.0), 0.0))[:, None]
                acc += base * val
            counters["rays"] += 5 * P
        return (acc / samples).reshape(H, W, 3)
