"""The numpy path tracer that ``transport.integrator``'s compiled kernels replaced, kept
as the reference the kernels are tested against (tests/test_kernels_pt.py): same formulas, same
random numbers, whole-array numpy operations on the numpy BSDFs (``transport.bsdfs``) and
emitters (``transport.emitters.EmitterSet``).

The random numbers: the kernels' counter-based per-lane generator (``transport.sampling_kernels.lane_key``
/ ``uniform1``) written again in numpy (:func:`lane_uniforms`), with the stream seed drawn from the
caller's ``Generator`` the same way (``transport.integrator.draw_seed``). Shadow rays towards points
are Mitsuba's unnormalised segments (``spawn_ray_to``), as in the kernels; the path loop does not
offset the emitter end (Mitsuba), ``shade_nee`` does by default (path reuse)."""
from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from transport.integrator import _group_by_bsdf  # the numpy grouping path reuse also uses
from transport.rays import SHADOW_EPSILON, spawn_offset
from transport.sampling import build_frame, max3, power_heuristic, to_local, to_world
from transport.scene import SurfaceInteraction
from transport.textures import hit_texture


_GAMMA = np.uint64(0x9E3779B97F4A7C15)


def lane_uniforms(seed, lanes, depth, dims) -> np.ndarray:
    """``(len(lanes), len(dims))`` uniforms: SplitMix64 output number ``lane·2^24 + depth·2^4 + dim``
    after ``seed`` (numpy uint64 arithmetic wraps modulo 2^64 in arrays)."""
    lanes = np.asarray(lanes, np.uint64)
    idx = ((lanes << np.uint64(24)) | np.uint64((int(depth) & 0xFFFFF) << 4))[:, None] + np.asarray(dims, np.uint64)
    z = np.uint64(seed) + idx * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * 2.0 ** -53


def draw_seed(rng):
    return rng.integers(0, 2 ** 64, dtype=np.uint64, endpoint=False)


def surface_interaction(self, hit):
    """Turn a :class:`~transport.rays.Hit` into surface points (float64, barycentric)."""
    valid = hit.prim >= 0
    prim = np.where(valid, hit.prim, 0)
    b1, b2 = hit.u, hit.v
    v0, e1, e2 = self._face_edges()
    p = v0[prim] + e1[prim] * b1[:, None] + e2[prim] * b2[:, None]
    ng = self.face_normals[prim]
    ns = ng
    smooth = self.prim_smooth_normals[prim] & valid
    if smooth.any():
        tri = self.faces[prim]
        b0 = 1.0 - b1 - b2
        Nv = self.normals
        ns_i = (Nv[tri[:, 0]] * b0[:, None] + Nv[tri[:, 1]] * b1[:, None] + Nv[tri[:, 2]] * b2[:, None])
        ln = np.sqrt(np.einsum("ij,ij->i", ns_i, ns_i))
        ns_i = ns_i / np.where(ln > 0, ln, 1.0)[:, None]
        ns = np.where(smooth[:, None], ns_i, ng)
    return SurfaceInteraction(valid=valid, p=p, t=hit.t, prim=np.where(valid, hit.prim, -1), ng=ng,
                              ns=ns, shape=np.where(valid, self.prim_shape[prim], -1),
                              bsdf=np.where(valid, self.prim_bsdf[prim], -1),
                              emitter=np.where(valid, self.emitter_set.prim_emitter[prim], -1))


def eval_bsdf_world(scene, bsdf_ids, ns, wi_world, wo_world, *, frame=None):
    """``f·|cos θo|`` and the BSDF-sampling pdf for world-space direction pairs, per lane BSDF.
    ``frame`` = ``build_frame(ns)`` when the caller has it already."""
    f = np.zeros((len(bsdf_ids), 3))
    pdf = np.zeros(len(bsdf_ids))
    s, t = build_frame(ns) if frame is None else frame
    wi = to_local(wi_world, s, t, ns)
    wo = to_local(wo_world, s, t, ns)
    for b, lanes in _group_by_bsdf(bsdf_ids):
        bsdf = scene.bsdfs[b]
        if not bsdf.has_smooth:
            continue
        f[lanes] = bsdf.eval(wi[lanes], wo[lanes])
        pdf[lanes] = bsdf.pdf(wi[lanes], wo[lanes])
    return f, pdf


def shade_nee(scene, p, ng, ns, bsdf_ids, wi_world, u_sel, u2, *, mis: bool = True, active=None, frame=None,
              offset_q: bool = True):
    """Next-event estimation at surface points.

    Returns ``(L, stats_rays)`` where ``L`` (n, 3) is the MIS-weighted (power heuristic, as Mitsuba)
    or, with ``mis=False``, full-weight direct radiance reflected towards ``wi_world``, visibility
    included. Lanes whose BSDF has no smooth component contribute 0 (Mitsuba does NEE only on
    ``Smooth`` BSDFs).
    """
    n = len(p)
    L = np.zeros((n, 3))
    es = scene.emitter_set
    if n == 0 or len(es) == 0:
        return L, 0
    smooth = np.array([b.has_smooth for b in scene.bsdfs])[bsdf_ids]
    if active is not None:
        smooth &= active
    if smooth.all():  # the common case: no gathers
        idx = slice(None)
    else:
        idx = np.flatnonzero(smooth)
        if len(idx) == 0:
            return L, 0
        p, ng, ns, bsdf_ids, wi_world, u_sel, u2 = (p[idx], ng[idx], ns[idx], bsdf_ids[idx], wi_world[idx],
                                                     u_sel[idx], u2[idx])
        frame = None if frame is None else (frame[0][idx], frame[1][idx])
    ds = es.sample(p, u_sel, u2)
    f, pdf_b = eval_bsdf_world(scene, bsdf_ids, ns, wi_world, ds.wi, frame=frame)
    contrib = f * ds.weight
    live = (contrib[:, 0] != 0) | (contrib[:, 1] != 0) | (contrib[:, 2] != 0)
    if mis:
        w = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_b))
        contrib *= w[:, None]
    # Shadow rays only where something would be added.
    live_idx = np.flatnonzero(live)
    if len(live_idx):
        pl, ngl, wil, dl = p[live_idx], ng[live_idx], ds.wi[live_idx], ds.dist[live_idx]
        o = spawn_offset(pl, ngl, wil)
        finite = np.isfinite(dl)
        occl = np.zeros(len(live_idx), bool)
        if finite.any():
            q = ds.q[live_idx][finite]
            nq = ds.nq[live_idx][finite]
            has_n = (nq[:, 0] != 0) | (nq[:, 1] != 0) | (nq[:, 2] != 0)
            if offset_q:  # shade_nee offsets emitter points; the path loop does not (Mitsuba's spawn_ray_to)
                q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wil[finite]), q)
            of = spawn_offset(pl[finite], ngl[finite], q - pl[finite])
            occl[finite] = scene.tracer.occluded(of, q - of, 1.0 - SHADOW_EPSILON)
        if (~finite).any():
            occl[~finite] = scene.tracer.occluded(o[~finite], wil[~finite], np.inf)
        contrib[live_idx[occl]] = 0.0
    L[idx] = contrib
    return L, len(live_idx)


def sample_bsdf_world(scene, bsdf_ids, ns, wi_world, u1, u2, *, frame=None):
    """Sample every lane's BSDF. Returns ``(wo_world, weight (n,3), pdf, eta, delta, valid)``."""
    n = len(bsdf_ids)
    wo_w = np.zeros((n, 3))
    weight = np.zeros((n, 3))
    pdf = np.zeros(n)
    eta = np.ones(n)
    delta = np.zeros(n, bool)
    valid = np.zeros(n, bool)
    s, t = build_frame(ns) if frame is None else frame
    wi = to_local(wi_world, s, t, ns)
    for b, lanes in _group_by_bsdf(bsdf_ids):
        bs = scene.bsdfs[b].sample(wi[lanes], u1[lanes], u2[lanes])
        wo_w[lanes] = to_world(bs.wo, s[lanes], t[lanes], ns[lanes])
        weight[lanes] = np.where(bs.valid[:, None], bs.weight, 0.0)
        pdf[lanes] = bs.pdf
        eta[lanes] = bs.eta
        delta[lanes] = bs.delta
        valid[lanes] = bs.valid
    return wo_w, weight, pdf, eta, delta, valid


def russian_roulette(beta, beta_max, eta, u, active: bool):
    """Mitsuba's Russian roulette on throughputs ``beta`` (rows) with row maxima ``beta_max``:
    where ``active``, survival with probability ``q = min(beta_max η², 0.95)`` (``u < q``) and
    ``beta / q`` for the survivors, 0 for the others. Returns ``(beta, survive)``."""
    if not active:
        return beta, np.ones(len(beta), bool)
    q = np.minimum(beta_max * eta * eta, 0.95)
    survive = u < q
    return np.where(survive[:, None], beta / np.where(q > 0, q, 1.0)[:, None], 0.0), survive


def trace_paths(scene, o, d, rng: np.random.Generator, *, beta0=None, depth0: int = 0,
                prev_p=None, prev_pdf=None, prev_delta=None, eta0=None,
                skip_first_emission: bool = False, max_depth: int | None = None,
                rr_depth: int | None = None, hide_emitters: bool | None = None,
                tmax=None, stats=None, seed=None) -> np.ndarray:
    """:func:`transport.integrator.trace_paths` in numpy (Mitsuba's ``path`` algorithm on whole
    arrays): the same arguments, random numbers and result, radiance along rays ``(o, d)`` times
    ``beta0``."""
    integ = scene.integrator
    max_depth = integ.max_depth if max_depth is None else max_depth
    rr_depth = integ.rr_depth if rr_depth is None else rr_depth
    hide_emitters = integ.hide_emitters if hide_emitters is None else hide_emitters
    if max_depth < 0:
        max_depth = np.iinfo(np.int32).max
    seed = draw_seed(rng) if seed is None else np.uint64(seed)
    stats = stats if stats is not None else SimpleNamespace(rays=0, invalid=0)
    n = len(o)
    L = np.zeros((n, 3))
    if max_depth == 0:  # Mitsuba returns nothing at all for max_depth = 0
        return L
    lane = np.arange(n)                                          # output slot of each live path
    beta = np.ones((n, 3)) if beta0 is None else np.array(beta0, np.float64)
    eta = np.ones(n) if eta0 is None else np.array(eta0, np.float64)
    p_prev = np.zeros((n, 3)) if prev_p is None else np.array(prev_p, np.float64)
    pdf_prev = np.ones(n) if prev_pdf is None else np.array(prev_pdf, np.float64)
    delta_prev = np.ones(n, bool) if prev_delta is None else np.array(prev_delta, bool)
    o = np.asarray(o, np.float64)
    d = np.asarray(d, np.float64)
    ray_tmax = tmax
    es = scene.emitter_set
    depth = depth0
    first = True
    while len(lane):
        hit = scene.tracer.intersect(o, d, ray_tmax)
        stats.rays += len(lane)
        ray_tmax = None
        si = surface_interaction(scene, hit)
        while depth == 0 and hide_emitters and np.any(si.valid & (si.emitter >= 0)):
            # hide_emitters (Mitsuba): camera rays pass through area emitters, no far limit after them.
            k = np.flatnonzero(si.valid & (si.emitter >= 0))
            o_k = spawn_offset(si.p[k], si.ng[k], d[k])
            hit_k = scene.tracer.intersect(o_k, d[k])
            stats.rays += len(k)
            for name in ("prim", "u", "v", "t"):
                getattr(hit, name)[k] = getattr(hit_k, name)
            si = surface_interaction(scene, hit)
        count_emission = not (first and skip_first_emission) and not (hide_emitters and depth == 0)

        # ----- Emission from the hit (MIS against the NEE that the previous vertex did) -----
        if count_emission:
            on_em = si.valid & (si.emitter >= 0)
            if on_em.any():
                k = np.flatnonzero(on_em)
                Le = es.eval_area(si.prim[k], -d[k], si.ns[k])
                pdf_em = np.where(delta_prev[k], 0.0, es.pdf_area(si.prim[k], p_prev[k], si.p[k], si.ng[k]))
                w = power_heuristic(pdf_prev[k], pdf_em)
                L[lane[k]] += beta[k] * Le * w[:, None]
            if es.environment >= 0:
                miss = ~si.valid
                if miss.any():
                    k = np.flatnonzero(miss)
                    pdf_em = np.where(delta_prev[k], 0.0, es.pdf_environment(len(k), d[k]))
                    w = power_heuristic(pdf_prev[k], pdf_em)
                    L[lane[k]] += beta[k] * es.eval_environment(d[k]) * w[:, None]
        first = False

        # ----- Continue only where one more vertex is allowed -----
        alive = si.valid & (depth + 1 < max_depth)
        if not alive.any():
            break
        k = np.flatnonzero(alive)
        lane, beta, eta = lane[k], beta[k], eta[k]
        p, ng, ns, bsdf_ids = si.p[k], si.ng[k], si.ns[k], si.bsdf[k]
        wi_w = -d[k]
        u = lane_uniforms(seed, lane, depth + 1, range(7))
        beta = beta * hit_texture(scene, si.prim[k], hit.u[k], hit.v[k], bsdf_ids)   # textured diffuse

        # ----- Emitter sampling -----
        frame = build_frame(ns)
        L_nee, n_shadow = shade_nee(scene, p, ng, ns, bsdf_ids, wi_w, u[:, 0], u[:, 1:3], frame=frame, offset_q=False)
        stats.rays += n_shadow
        L[lane] += beta * L_nee

        # ----- BSDF sampling -----
        wo_w, weight, pdf, bs_eta, bs_delta, valid = sample_bsdf_world(
            scene, bsdf_ids, ns, wi_w, u[:, 3], u[:, 4:6], frame=frame)
        beta = beta * weight
        eta = eta * bs_eta
        depth += 1

        # ----- Russian roulette (Mitsuba: after depth += 1, active when depth >= rr_depth) -----
        beta_max = max3(beta)
        beta, survive = russian_roulette(beta, beta_max, eta, u[:, 6], depth >= rr_depth)
        keep = valid & survive & (beta_max > 0)
        bad = ~np.isfinite(beta[:, 0] + beta[:, 1] + beta[:, 2])
        if bad.any():
            stats.invalid += int(bad.sum())
            keep &= ~bad
        k = np.flatnonzero(keep)
        lane, beta, eta = lane[k], beta[k], eta[k]
        d = wo_w[k]
        o = spawn_offset(p[k], ng[k], d)
        p_prev, pdf_prev, delta_prev = p[k], pdf[k], bs_delta[k]
    return L
