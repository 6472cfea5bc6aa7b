"""Spectral path tracing with C carried wavelengths and per-wavelength path pdfs (paper §5).

Each camera path carries ``C`` wavelengths ``λ_0..λ_{C-1}`` (``lam (n, C)``) drawn by a wavelength
strategy (:class:`~transport.spectral.strategy.WavelengthStrategy`), and is traced with the
*driving* wavelength ``λ_0``: BSDF lobes, dispersive refraction and NEE/BSDF MIS use λ_0. Per path
the tracer keeps

* ``β_i = F(x̄, λ_i) / p(x̄|λ_0)`` — the throughput of wavelength i over the driving path pdf, and
* ``r_j = p(x̄|λ_j) / p(x̄|λ_0)`` — the path pdf under each carried wavelength relative to λ_0
  (direction pdfs at every vertex evaluated under λ_j; a delta dispersive refraction sets
  ``r_j = 0`` for the wavelengths whose index differs; free-flight distance pdfs in chromatic
  media). Scenes without dispersion or chromatic media keep ``r ≡ 1`` and never compute it (no
  cost for spectral features a scene does not have).

Every emission or NEE event adds ``Σ_i rgbbar(λ_i)·β_i·L_e(λ_i)·W_i`` (times MIS) to the pixel. The
spectral weight ``W = weight(plam, r)`` is the method's own function, passed in with its strategy:
SMIS, SMIS_i and CMIS in ``estimators.spectral``, the single-wavelength methods and HeroMIS in
``baselines.spectral``. A quadrature strategy (CMIS) draws a driver on lane 0 that is only traced,
and ``r`` over its N quadrature nodes.

With ``r ≡ 1`` and Mitsuba's stratified sampler, the SMIS weighting is Mitsuba's own spectral film
estimator ``Y_norm · (1/C) Σ_i rgbbar(λ_i) L(λ_i) / p(λ_i)`` (``../shared/mitsuba/NOTES.md`` §5.2).
The scene's spectral data comes from :func:`transport.spectral.view.spectral_view`; homogeneous
chromatic media with null boundaries are supported (:mod:`transport.spectral.media`).

Random numbers: the caller's generator gives the camera rays and wavelengths, then one stream
seed; each path segment's 8 uniforms are the path kernels' counter-based numbers of (seed, path,
segment) (:func:`transport.spectral.spectrum_kernels.path_uniforms`), so a path's numbers do not
depend on the order or grouping in which paths are processed.

This numpy tracer is the reference. Renders use the compiled loop of
:mod:`transport.spectral.compiled` where it covers the scene and method (``r`` over the carried
wavelengths only: CMIS with ``r`` tracked over its quadrature nodes stays here), which takes the same
random numbers (drawing each segment's uniforms in
the kernel) and gives the same estimates to rounding.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..emitters import EnvmapEmitter, SpotEmitter, spot_falloff
from ..integrator import BLOCK_PIXELS, camera_rays, draw_seed, path_depth_bound
from ..parallel import default_mode, run_blocks
from ..progressive import ProgressiveRenderer
from ..rays import SHADOW_EPSILON, spawn_offset
from ..sampling import build_frame, dot, power_heuristic, to_local, to_world
from ..spectra import film_srgb
from .adaptive import adaptive_wavelength_pdf
from .compiled import supports, trace_spectral_compiled, warm_up_compiled
from .media import MediumTopology, free_flight_factors, sample_free_flight, transmittance
from .spectrum_kernels import path_uniforms
from .stats import SpectralPathStats
from .strategy import WavelengthStrategy
from .view import SpectralView, spectral_view, tracks_pdf_ratios

__all__ = ["SpectralPathStats", "trace_spectral", "render_spectral_pass", "SpectralPathTracer"]


def _group(ids: np.ndarray):
    if len(ids) == 0:
        return
    order = np.argsort(ids, kind="stable")
    s = ids[order]
    cuts = np.flatnonzero(np.diff(s)) + 1
    for a, b in zip(np.concatenate([[0], cuts]), np.concatenate([cuts, [len(order)]])):
        yield int(s[a]), order[a:b]


class _EmissionTable:
    """``L_e(λ)`` of every emitter at each path's wavelengths, evaluated once per block of paths
    (the wavelengths of a path never change), or on demand when the table would be large."""

    MAX_ENTRIES = 1 << 22

    def __init__(self, view, lam):
        self.view, self.lam = view, lam
        E = len(view.emitter_spectra)
        self.table = None
        if 0 < E and E * lam.size <= self.MAX_ENTRIES:
            self.table = np.stack([sp.eval(lam) for sp in view.emitter_spectra])   # (E, n, C)

    def __call__(self, emitter_ids, lanes):
        """``L_e`` (m, C) of emitters ``emitter_ids`` (m,) (−1: none) for original paths ``lanes``."""
        if self.table is not None:
            e = np.maximum(emitter_ids, 0)
            return np.where((emitter_ids >= 0)[:, None], self.table[e, lanes], 0.0)
        Le = np.zeros((len(lanes), self.lam.shape[1]))
        for e, g in _group(emitter_ids):
            if e >= 0:
                Le[g] = self.view.emitter_spectra[e].eval(self.lam[lanes[g]])
        return Le


class _QuadratureNodes:
    """The ``"cmis"`` quadrature nodes ``ξ_k`` (n, N) of each original path, and the path pdfs under
    them: free-flight distance pdfs (σt at the nodes cached per medium: a path's nodes never
    change) and dispersive BSDF sampling pdfs."""

    def __init__(self, view, nodes):
        self.view, self.nodes, self.sigma_t = view, nodes, {}

    def free_flight_pdf(self, med_ids, lanes, t, scattered):
        """``p(t | ξ_k)`` (m, N) of the free flights of paths ``lanes`` in media ``med_ids``."""
        st = np.zeros((len(lanes), self.nodes.shape[1]))
        for mid, g in _group(med_ids):
            if mid >= 0:
                if mid not in self.sigma_t:
                    self.sigma_t[mid] = np.maximum(self.view.media[mid].sigma_t.eval(self.nodes), 0.0)
                st[g] = self.sigma_t[mid][lanes[g]]
        return free_flight_factors(st, 0.0, t, scattered)[1]

    def bsdf_pdf(self, bsdf, wi, u1, u2, lanes):
        """Pdfs (m, N) under the nodes of the direction ``bsdf`` samples under lane 0 (the driver)."""
        return bsdf.sample(wi, u1, u2, self.nodes[lanes]).pdf


def _medium_coeffs(view, med_ids, lam):
    """``(σt, σs)`` (m, C) of media ``med_ids`` (m,) (−1: vacuum, zeros) at ``lam`` (m, C)."""
    st = np.zeros(lam.shape)
    ss = np.zeros(lam.shape)
    for mid, g in _group(med_ids):
        if mid >= 0:
            st[g], ss[g] = view.media[mid].coefficients(lam[g])
    return st, ss


def _shadow_transmittance(scene, view, topo, p, ng, q, nq, med0, lam, stats):
    """Spectral transmittance (m, C) from points ``p`` to ``q`` through media and null surfaces.

    ``ng``/``nq`` are normals to offset the ends off their surfaces (None or zero rows for medium
    points and point lights); ``q`` may be at infinity (``nq`` ignored, then ``q`` is a direction
    given as ``p + d·inf`` is not representable, see ``directions``). A non-null surface on the
    segment blocks it (transmittance 0).
    """
    m = len(p)
    T = np.ones(lam.shape)
    d = q - p
    dist = np.sqrt(dot(d, d))
    d = d / np.where(dist > 0, dist, 1.0)[:, None]
    o = p.copy()
    if ng is not None:
        has = np.any(ng != 0, axis=1)
        o[has] = spawn_offset(p[has], ng[has], d[has])
    tgt = q.copy()
    if nq is not None:
        has = np.any(nq != 0, axis=1)
        tgt[has] = spawn_offset(q[has], nq[has], -d[has])
    rem = np.sqrt(dot(tgt - o, tgt - o)) * (1.0 - SHADOW_EPSILON)
    med = med0.copy()
    live = np.arange(m)
    for _ in range(64):
        if not len(live):
            break
        hit = scene.tracer.intersect(o[live], d[live], rem[live])
        stats.rays += len(live)
        valid = hit.prim >= 0
        seg = np.where(valid, hit.t, rem[live])
        st, _ = _medium_coeffs(view, med[live], lam[live])
        T[live] *= transmittance(st, seg)
        prim = np.where(valid, hit.prim, 0)
        blocked = valid & ~topo.prim_null[prim]
        T[live[blocked]] = 0.0
        through = valid & ~blocked
        idx = live[through]
        if len(idx):
            ph = o[idx] + hit.t[through][:, None] * d[idx]
            ngh = scene.face_normals[hit.prim[through]]
            med[idx] = topo.target(hit.prim[through], ngh, d[idx], med[idx])
            o[idx] = spawn_offset(ph, ngh, d[idx])
            rem[idx] = rem[idx] - hit.t[through]
        live = idx
    if len(live):
        T[live] = 0.0   # more than 64 null crossings: give up (counted as blocked)
    return T


def _shadow_transmittance_env(scene, view, topo, p, ng, d, med0, lam, stats):
    """As :func:`_shadow_transmittance` for directions ``d`` to an environment (infinite segments)."""
    far = p + d * 1e7
    T = _shadow_transmittance(scene, view, topo, p, ng, far, None, med0, lam, stats)
    # The last segment runs to infinity: any medium left is opaque unless σt = 0 (handled by
    # transmittance() with the 1e7 length to machine precision).
    return T


class _SpectralPaths:
    """The live paths of one block: per-path state arrays, all indexed by live path (``lane`` maps
    each to its original camera path). ``r`` and ``plam`` are kept only where ``r`` is tracked."""

    FIELDS = ("lane", "beta", "W", "lam", "plam", "r", "eta", "depth", "med", "o", "d", "p_prev",
              "pdf_prev", "delta_prev")

    def __init__(self, **state):
        for k in self.FIELDS:
            setattr(self, k, state[k])

    def __len__(self):
        return len(self.lane)


@dataclass
class _Trace:
    """What every stage of one block's path loop reads: the scene, its spectral view, the method's
    weight function and the film accumulator ``S`` (n, C)."""

    scene: object
    view: SpectralView
    weight: object
    S: np.ndarray
    stats: SpectralPathStats
    track_r: bool
    quad: object
    topo: object
    emission: _EmissionTable
    smooth_of: np.ndarray
    null_of: np.ndarray

    @property
    def has_media(self):
        return bool(self.view.media)


def _shadow(tc: _Trace, pp, ngp, ds, live, med_start, lam_s):
    """Visibility (no media) or spectral transmittance (media) of the NEE samples ``ds[live]``
    from points ``pp``: (m, 1) or (m, C)."""
    scene, stats = tc.scene, tc.stats
    m = len(pp)
    wi_s, dist_s, q_s, nq_s = ds.wi[live], ds.dist[live], ds.q[live], ds.nq[live]
    fin = np.isfinite(dist_s)
    all_fin = bool(fin.all())
    if not tc.has_media:
        vis = np.ones(m)
        occl = np.zeros(m, bool)
        if all_fin:
            has_n = np.any(nq_s != 0, axis=1)
            q = np.where(has_n[:, None], spawn_offset(q_s, np.where(has_n[:, None], nq_s, 1.0), -wi_s), q_s)
            occl = scene.tracer.occluded_between(pp, ngp, q, None)
        else:
            if fin.any():
                q, nq = q_s[fin], nq_s[fin]
                has_n = np.any(nq != 0, axis=1)
                q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wi_s[fin]), q)
                occl[fin] = scene.tracer.occluded_between(pp[fin], ngp[fin] if ngp is not None else None, q, None)
            o_inf = pp[~fin] if ngp is None else spawn_offset(pp[~fin], ngp[~fin], wi_s[~fin])
            occl[~fin] = scene.tracer.occluded(o_inf, wi_s[~fin], np.inf)
        stats.rays += m
        vis[occl] = 0.0
        return vis[:, None]
    T = np.zeros(lam_s.shape)
    if fin.any():
        f = np.flatnonzero(fin)
        T[f] = _shadow_transmittance(scene, tc.view, tc.topo, pp[f], None if ngp is None else ngp[f], q_s[f],
                                     nq_s[f], med_start[f], lam_s[f], stats)
    if (~fin).any():
        f = np.flatnonzero(~fin)
        T[f] = _shadow_transmittance_env(scene, tc.view, tc.topo, pp[f], None if ngp is None else ngp[f], wi_s[f],
                                         med_start[f], lam_s[f], stats)
    return T


def _free_flight(tc: _Trace, P: _SpectralPaths, hit, si, u):
    """Sample free flights in media with σt(λ_0); update β, r and W. Returns ``(scat, pos_med)``:
    which paths scatter in their medium, and where."""
    m = len(P)
    scat = np.zeros(m, bool)
    pos_med = None
    k = np.flatnonzero(P.med >= 0)
    if len(k):
        st, ss = _medium_coeffs(tc.view, P.med[k], P.lam[k])
        t_surf = np.where(si.valid[k], hit.t[k], np.inf)
        t = sample_free_flight(st[:, 0], u[k, 7])
        sc = t < t_surf
        f_ff, p_ff = free_flight_factors(st, ss, np.where(sc, t, t_surf), sc)
        p0 = p_ff[:, 0]
        ok = p0 > 0
        P.beta[k] *= np.where(ok[:, None], f_ff / np.where(ok, p0, 1.0)[:, None], 0.0)
        if tc.track_r:
            if tc.quad is not None:            # distance pdfs under the nodes' σt
                p_ff = tc.quad.free_flight_pdf(P.med[k], P.lane[k], np.where(sc, t, t_surf), sc)
            P.r[k] *= np.where(ok[:, None], p_ff / np.where(ok, p0, 1.0)[:, None], 0.0)
            P.W[k] = tc.weight(P.plam[k], P.r[k])
        scat[k] = sc & ok
        pos_med = np.zeros((m, 3))
        pos_med[k] = P.o[k] + np.where(sc & ok, t, 0.0)[:, None] * P.d[k]
    return scat, pos_med


def _emission(tc: _Trace, P: _SpectralPaths, si, surf, scat, show):
    """Emission at surface hits and from the environment, MIS against the previous vertex's NEE."""
    es, S = tc.scene.emitter_set, tc.S
    on_em = surf & (si.emitter >= 0) & show
    if on_em.any():
        k = np.flatnonzero(on_em)
        front = dot(-P.d[k], si.ns[k]) > 0
        Le = tc.emission(np.where(front, si.emitter[k], -1), P.lane[k])
        pdf_em = np.where(P.delta_prev[k], 0.0, es.pdf_area(si.prim[k], P.p_prev[k], si.p[k], si.ng[k]))
        w = power_heuristic(P.pdf_prev[k], pdf_em)
        S[P.lane[k]] += P.beta[k] * Le * P.W[k] * w[:, None]
    if es.environment >= 0:
        k = np.flatnonzero(~si.valid & ~scat & show)
        if len(k):
            Le = tc.emission(np.full(len(k), es.environment), P.lane[k])
            env = es.emitters[es.environment]
            if isinstance(env, EnvmapEmitter):
                Le = Le * tc.view.envmap.texture(env, P.d[k], P.lam[k])
                pdf_env = es.pdf_environment(len(k), P.d[k])
            else:
                pdf_env = es.pdf_environment(len(k))
            pdf_em = np.where(P.delta_prev[k], 0.0, pdf_env)
            w = power_heuristic(P.pdf_prev[k], pdf_em)
            S[P.lane[k]] += P.beta[k] * Le * P.W[k] * w[:, None]


def _nee_geometry(es, ds, pdf_other):
    """``(geo, w_mis)`` of NEE samples ``ds``: the emitter-sampling weight (``1/pdf``, or
    ``1/(P_sel r²)`` for delta lights, ``1/P_sel`` for a directional light at infinity) and the
    power heuristic against ``pdf_other``."""
    sel = es.select_pmf[np.maximum(ds.emitter, 0)]
    r2 = np.where(np.isinf(ds.dist), 1.0, ds.dist ** 2)
    geo = np.where(ds.delta, 1.0 / np.maximum(sel * r2, 1e-300),
                   np.divide(1.0, ds.pdf, out=np.zeros(len(ds.pdf)), where=ds.pdf > 0))
    w_mis = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_other))
    return geo, w_mis


def _nee_emission(tc: _Trace, ds, lanes):
    """``L_e`` (m, C) of NEE samples ``ds`` for original paths ``lanes``: the emitter's spectrum,
    times a spot's falloff towards the receiver or an envmap's texels in the sampled direction."""
    es = tc.scene.emitter_set
    Le = tc.emission(ds.emitter, lanes)
    for e, g in _group(ds.emitter):
        em = es.emitters[e] if e >= 0 else None
        if isinstance(em, SpotEmitter):
            M, w = em.to_local, ds.wi[g]
            local = np.stack([-(M[j, 0] * w[:, 0] + M[j, 1] * w[:, 1] + M[j, 2] * w[:, 2]) for j in range(3)], 1)
            Le[g] *= spot_falloff(em, local)[:, None]
        elif isinstance(em, EnvmapEmitter):
            Le[g] *= tc.view.envmap.texture(em, ds.wi[g], tc.emission.lam[lanes[g]])
    return Le


def _medium_vertices(tc: _Trace, P: _SpectralPaths, ks, x, u):
    """NEE (phase function, power heuristic vs phase sampling) and phase sampling at the medium
    scattering vertices ``ks`` at points ``x``. Returns the next-segment part of these paths."""
    es, view, S = tc.scene.emitter_set, tc.view, tc.S
    dm = P.d[ks]
    ds = es.sample(x, u[ks, 0], u[ks, 1:3]) if len(es) else None
    ph_nee = np.zeros(len(ks))
    if ds is not None:
        for mid, g in _group(P.med[ks]):
            ph_nee[g] = view.media[mid].phase(dot(dm[g], ds.wi[g]))
        geo, w_mis = _nee_geometry(es, ds, ph_nee)
        Le = _nee_emission(tc, ds, P.lane[ks])
        contrib = P.beta[ks] * Le * P.W[ks] * (ph_nee * geo * w_mis)[:, None]
        live = np.flatnonzero(np.any(contrib != 0, axis=1))
        if len(live):
            Tr = _shadow(tc, x[live], None, ds, live, P.med[ks][live], P.lam[ks][live])
            S[P.lane[ks][live]] += contrib[live] * Tr
    # Phase sampling: f/p = 1 for every wavelength (the phase function is achromatic)
    wo = np.zeros((len(ks), 3))
    pdf_ph = np.zeros(len(ks))
    for mid, g in _group(P.med[ks]):
        wo[g] = view.media[mid].sample_phase(dm[g], u[ks[g], 3:5])
        pdf_ph[g] = view.media[mid].phase(dot(dm[g], wo[g]))
    return (ks, x, wo, x, pdf_ph, np.zeros(len(ks), bool), P.med[ks], np.zeros(len(ks), bool))


def _surface_nee(tc: _Trace, P: _SpectralPaths, si, kb, frame, wi, u):
    """Next-event estimation at the surface vertices ``kb`` whose BSDF has a smooth lobe."""
    es, bsdfs, S = tc.scene.emitter_set, tc.view.bsdfs, tc.S
    p, ng, ns, bids = si.p[kb], si.ng[kb], si.ns[kb], si.bsdf[kb]
    s_f, t_f = frame
    lam_b = P.lam[kb]
    C = P.beta.shape[1]
    nee = np.flatnonzero(tc.smooth_of[bids])
    if not (len(nee) and len(es)):
        return
    ds = es.sample(p[nee], u[kb[nee], 0], u[kb[nee], 1:3])
    wo_l = to_local(ds.wi, s_f[nee], t_f[nee], ns[nee])
    f = np.zeros((len(nee), C))
    pdf_b = np.zeros(len(nee))
    wi_n, lam_n = wi[nee], lam_b[nee]
    for b, g in _group(bids[nee]):
        wi_g, wo_g = wi_n[g], wo_l[g]
        f[g] = bsdfs[b].eval(wi_g, wo_g, lam_n[g])
        pdf_b[g] = bsdfs[b].pdf(wi_g, wo_g, lam_n[g, :1])[:, 0]
    geo, w_mis = _nee_geometry(es, ds, pdf_b)
    Le = _nee_emission(tc, ds, P.lane[kb[nee]])
    kk = kb[nee]
    contrib = P.beta[kk] * f * Le * P.W[kk] * (geo * w_mis)[:, None]
    live = np.flatnonzero(np.any(contrib != 0, axis=1))
    if len(live):
        if tc.has_media:
            start = tc.topo.target(si.prim[kk][live], ng[nee][live], ds.wi[live], P.med[kk][live])
        else:
            start = None
        Tr = _shadow(tc, p[nee][live], ng[nee][live], ds, live, start, lam_b[nee][live])
        S[P.lane[kk][live]] += contrib[live] * Tr


def _surface_vertices(tc: _Trace, P: _SpectralPaths, si, kb, u):
    """NEE and BSDF sampling under the driving wavelength at the surface vertices ``kb``; update
    β, r, W and η. Returns the next-segment part of these paths."""
    bsdfs, quad = tc.view.bsdfs, tc.quad
    p, ng, ns, bids = si.p[kb], si.ng[kb], si.ns[kb], si.bsdf[kb]
    mb = len(kb)
    C = P.beta.shape[1]
    s_f, t_f = build_frame(ns)
    wi = to_local(-P.d[kb], s_f, t_f, ns)
    lam_b = P.lam[kb]
    _surface_nee(tc, P, si, kb, (s_f, t_f), wi, u)

    # BSDF sampling under the driving wavelength
    wo_w = np.zeros((mb, 3))
    f_s = np.zeros((mb, C))
    pdf_s = np.zeros((mb, P.r.shape[1] if tc.track_r else 1))
    delta = np.zeros(mb, bool)
    valid = np.zeros(mb, bool)
    bs_eta = np.ones(mb)
    u_b = u[kb]
    for b, g in _group(bids):
        bs = bsdfs[b].sample(wi[g], u_b[g, 3], u_b[g, 4:6], lam_b[g])
        wo_w[g] = to_world(bs.wo, s_f[g], t_f[g], ns[g])
        f_s[g], delta[g], valid[g], bs_eta[g] = bs.f, bs.delta, bs.valid, bs.eta
        if not tc.track_r or (quad is not None and not bsdfs[b].dispersive):
            pdf_s[g] = bs.pdf[:, :1]        # the same for every wavelength
        elif quad is None:
            pdf_s[g] = bs.pdf
        else:                               # same direction (lane 0 drives), pdfs under the nodes
            pdf_s[g] = quad.bsdf_pdf(bsdfs[b], wi[g], u_b[g, 3], u_b[g, 4:6], P.lane[kb[g]])
    pdf0 = pdf_s[:, 0]
    safe0 = np.where(pdf0 > 0, pdf0, 1.0)
    P.beta[kb] *= np.where(valid[:, None], f_s / safe0[:, None], 0.0)
    if tc.track_r:
        P.r[kb] *= np.where(valid[:, None], pdf_s / safe0[:, None], 0.0)
        P.W[kb] = tc.weight(P.plam[kb], P.r[kb])
    P.eta[kb] *= bs_eta
    P.beta[kb[~valid]] = 0.0
    new_med = tc.topo.target(si.prim[kb], ng, wo_w, P.med[kb]) if tc.has_media else P.med[kb]
    return (kb, spawn_offset(p, ng, wo_w), wo_w, p, pdf0, delta, new_med, np.zeros(mb, bool))


def _roulette_and_compact(tc: _Trace, P: _SpectralPaths, next_parts, u, rr_depth):
    """Join the next-segment parts, apply Russian roulette (Mitsuba: after depth += 1, active
    when depth >= rr_depth; null crossings are exempt) and keep the live, finite paths."""
    if len(next_parts) == 1:
        idx, o, d, p_prev, pdf_prev, delta_prev, med, crossing = next_parts[0]
    else:
        idx, o, d, p_prev, pdf_prev, delta_prev, med, crossing = (
            np.concatenate([pt[j] for pt in next_parts]) for j in range(8))
    beta, eta = P.beta[idx], P.eta[idx]
    depth = P.depth[idx] + np.where(crossing, 0, 1)
    beta_max = beta.max(axis=1)
    rr = (depth >= rr_depth) & ~crossing
    if rr.any():
        q = np.minimum(beta_max * eta * eta, 0.95)
        survive = ~rr | (u[idx, 6] < q)
        beta = np.where((rr & survive)[:, None], beta / np.where(q > 0, q, 1.0)[:, None], beta)
        keep = survive & (beta_max > 0)
    else:
        keep = beta_max > 0
    bad = ~np.isfinite(beta).all(axis=1)
    if bad.any():
        tc.stats.invalid += int(bad.sum())
        keep &= ~bad
    k2 = np.flatnonzero(keep)
    final = idx[k2]                              # one gather from this bounce's arrays
    r, plam = (P.r[final], P.plam[final]) if tc.track_r else (P.r, P.plam)
    return _SpectralPaths(lane=P.lane[final], W=P.W[final], lam=P.lam[final], r=r, plam=plam,
                          beta=beta[k2], eta=eta[k2], depth=depth[k2], med=med[k2], o=o[k2], d=d[k2],
                          p_prev=p_prev[k2], pdf_prev=pdf_prev[k2], delta_prev=delta_prev[k2])


def _bounce(tc: _Trace, P: _SpectralPaths, ray_tmax, max_depth, rr_depth, hide_emitters, seed, segment):
    """One segment of every live path: intersect, free flight, emission, then the null crossings,
    medium vertices and surface vertices, with the segment's uniforms (:func:`path_uniforms`).
    Returns the surviving paths, or None when none go on."""
    scene = tc.scene
    hit = scene.tracer.intersect(P.o, P.d, ray_tmax)
    tc.stats.rays += len(P)
    si = scene.surface_interaction(hit, P.o, P.d)
    u = path_uniforms(seed, P.lane, segment)
    if tc.has_media:
        scat, pos_med = _free_flight(tc, P, hit, si, u)
    else:
        scat, pos_med = np.zeros(len(P), bool), None
    surf = si.valid & ~scat
    show = ~(hide_emitters & (P.depth == 0))
    _emission(tc, P, si, surf, scat, show)

    bid_all = np.where(surf, si.bsdf, 0)
    is_null = surf & tc.null_of[bid_all]
    deep_ok = P.depth + 1 < max_depth
    next_parts = []     # (path idx, new o, new d, p_prev, pdf_prev, delta_prev, med, crossing)
    kn = np.flatnonzero(is_null)
    if len(kn):         # null boundaries: continue straight on, no bounce
        pn, ngn = si.p[kn], si.ng[kn]
        new_med = tc.topo.target(si.prim[kn], ngn, P.d[kn], P.med[kn]) if tc.has_media else P.med[kn]
        next_parts.append((kn, spawn_offset(pn, ngn, P.d[kn]), P.d[kn], P.p_prev[kn], P.pdf_prev[kn],
                           P.delta_prev[kn], new_med, np.ones(len(kn), bool)))
    if tc.has_media and scat.any():
        ks = np.flatnonzero(scat & deep_ok)
        if len(ks):
            next_parts.append(_medium_vertices(tc, P, ks, pos_med[ks], u))
    kb = np.flatnonzero(surf & ~is_null & deep_ok)
    if len(kb):
        next_parts.append(_surface_vertices(tc, P, si, kb, u))
    if not next_parts:
        return None
    return _roulette_and_compact(tc, P, next_parts, u, rr_depth)


def trace_spectral(scene, view: SpectralView, o, d, lam, plam, rng: np.random.Generator, *,
                   weight, tmax=None, stats: SpectralPathStats | None = None, nodes=None) -> np.ndarray:
    """Trace camera rays ``(o, d)`` carrying wavelengths ``lam`` and return linear sRGB (n, 3).

    Mitsuba ``path``/``volpath`` semantics (``max_depth``, ``rr_depth``, ``hide_emitters``;
    power-heuristic MIS between NEE and BSDF/phase sampling computed under the driving wavelength;
    NEE only on BSDFs with a smooth lobe; medium scattering counts as a bounce, null boundaries do
    not); the spectral weighting is described in the module docstring. In media, free-flight
    distances are sampled with σt(λ_0) and NEE shadow rays carry the spectral transmittance
    through media and null boundaries (:mod:`transport.spectral.media`).

    Parameters
    ----------
    lam, plam : ndarray (n, C)
        Wavelengths (nm) and their technique densities p(λ_j); lane 0 drives the path.
    weight : callable
        The method's spectral weight ``weight(plam, r) -> W`` (n, C).
    nodes : ndarray (n, N), optional
        A quadrature over techniques (CMIS): the nodes ``ξ_k`` of the marginal, lane 0 equal to
        ``lam[:, 0]`` (None where no pdf depends on λ); ``r`` is then tracked over the nodes.
    """
    integ = scene.integrator
    max_depth = path_depth_bound(integ.max_depth)  # -1: unbounded, up to the hard bound
    stats = stats if stats is not None else SpectralPathStats()
    n, C = lam.shape
    if max_depth == 0 or n == 0:     # Mitsuba returns nothing at all for max_depth = 0
        return np.zeros((n, 3))
    if nodes is not None and not np.array_equal(nodes[:, 0], lam[:, 0]):
        raise ValueError("trace_spectral: the first quadrature node must be the driving wavelength")
    has_media = bool(view.media)
    track_r = tracks_pdf_ratios(view) and (C if nodes is None else nodes.shape[1]) > 1
    r = np.ones((n, C) if nodes is None else nodes.shape) if track_r else None   # p(x̄|λ_j) / p(x̄|λ_0)
    bsdfs = view.bsdfs
    # (one dummy entry for a scene without shapes: its rays all miss, the lookups are then masked)
    tc = _Trace(scene=scene, view=view, weight=weight, S=np.zeros((n, C)), stats=stats, track_r=track_r,
                quad=None if nodes is None else _QuadratureNodes(view, nodes),
                topo=MediumTopology(scene, view) if has_media else None,
                emission=_EmissionTable(view, lam),
                smooth_of=np.array([b.has_smooth for b in bsdfs] or [False], bool),
                null_of=np.array([b.is_null for b in bsdfs] or [False], bool))
    P = _SpectralPaths(lane=np.arange(n), beta=np.ones((n, C)), W=weight(plam, r), lam=lam, plam=plam, r=r,
                       eta=np.ones(n), depth=np.zeros(n, np.int64),
                       med=np.full(n, scene.camera.medium if has_media else -1, np.int64),
                       o=np.asarray(o, np.float64), d=np.asarray(d, np.float64), p_prev=np.zeros((n, 3)),
                       pdf_prev=np.ones(n), delta_prev=np.ones(n, bool))
    ray_tmax = tmax
    seed = draw_seed(rng)
    segment = 1
    while P is not None and len(P):
        P = _bounce(tc, P, ray_tmax, max_depth, integ.rr_depth, integ.hide_emitters, seed, segment)
        ray_tmax = None
        segment += 1

    # ----- Film: rgb = Y_norm · Σ_i rgbbar(λ_i) S_i  (the 1/C and 1/p(λ_i) are inside W) -----
    S = tc.S
    bad = ~np.isfinite(S).all(axis=1)
    if bad.any():
        stats.invalid += int(bad.sum())
        S[bad] = 0.0
    return film_srgb(S, lam)


def _render_block(scene, view, strategy, sampler, items, n_pix, seed_seq, compiled):
    rng = np.random.default_rng(seed_seq)
    stats = SpectralPathStats()
    pixels = items % n_pix
    o, d, tmax = camera_rays(scene, pixels, rng)
    lam, plam, nodes = strategy.draw_wavelengths(sampler, rng, len(pixels), tracks_pdf_ratios(view))
    if compiled:
        rgb = trace_spectral_compiled(scene, view, o, d, lam, plam, rng, weight=strategy.weight,
                                      weight_kernel=strategy.weight_kernel, tmax=tmax, stats=stats)
    else:
        rgb = trace_spectral(scene, view, o, d, lam, plam, rng, weight=strategy.weight, tmax=tmax, stats=stats,
                             nodes=nodes)
    return pixels, rgb, stats


def _render_block_of_strategy(scene, strategy, items, n_pix, seed_seq, compiled, sampler):
    """A block for :func:`transport.parallel.run_blocks`: the view and (unless given) the sampler
    come from the scene (cached on it, so forked workers inherit them instead of unpickling them
    per block)."""
    view = spectral_view(scene)
    sampler = strategy.sampler(view) if sampler is None else sampler
    return _render_block(scene, view, strategy, sampler, items, n_pix, seed_seq, compiled)


def render_spectral_pass(scene, strategy: WavelengthStrategy, seed_seq: np.random.SeedSequence,
                         spp: int = 1, *, compiled: bool = True, sampler=None):
    """One pass of spectral path tracing: ``spp`` paths per pixel; returns ``(image (H,W,3), stats)``.

    Paths are cut into fixed blocks (fewer paths per block when C is large, to bound memory), each
    with its own stream from ``seed_seq.spawn``, so the image does not depend on thread scheduling.
    ``compiled``: use the compiled path loop where it covers the scene and method
    (:func:`transport.spectral.compiled.supports`; on threads, its kernels release the GIL), else
    the numpy tracer (forked workers by default); the two agree to rounding. ``sampler``: the
    wavelength pdf, where not the strategy's fixed one (the adaptive pdf).
    """
    view = spectral_view(scene)  # build (and cache on the scene) before any worker forks
    W, H = scene.camera.width, scene.camera.height
    n_pix = W * H
    n_items = n_pix * spp
    lanes = int(strategy.count)
    if strategy.quadrature:
        lanes += 1                   # the driver's lane
        if tracks_pdf_ratios(view):  # the nodes' arrays, ~37 kB a path: 4096-path blocks (~150 MB)
            lanes = max(lanes, 16)
    block = max(1024, min(BLOCK_PIXELS, (BLOCK_PIXELS * 4) // lanes))
    starts = list(range(0, n_items, block))
    children = seed_seq.spawn(len(starts))
    scene.tracer
    scene.emitter_set
    compiled = bool(compiled) and supports(view, strategy)
    if compiled:
        warm_up_compiled(scene, view, strategy)
    # The per-block kernels (draws, uniforms) compiled or loaded here, not in each worker.
    strategy.draw_wavelengths(strategy.sampler(view) if sampler is None else sampler, np.random.default_rng(0), 1,
                              tracks_pdf_ratios(view))
    path_uniforms(0, np.zeros(1, np.int64), 1)
    results = run_blocks(scene, _render_block_of_strategy,
                         [(strategy, np.arange(a, min(a + block, n_items)), n_pix, ss, compiled, sampler)
                          for a, ss in zip(starts, children)],
                         mode=default_mode(prefer="threads") if compiled else None)
    img = np.zeros((3, n_pix))
    stats = SpectralPathStats()
    for pixels, rgb, st in results:
        for c in range(3):
            img[c] += np.bincount(pixels, weights=rgb[:, c], minlength=n_pix)
        stats.add(st)
    return (img.T / spp).reshape(H, W, 3), stats


class SpectralPathTracer(ProgressiveRenderer):
    """Spectral path tracer with a wavelength strategy (the spectral methods' shared core).

    Parameters
    ----------
    wavelengths : int, optional
        C, wavelengths carried per path.
    draw : {"stratified", "iid", "hero"}, optional
    pdf : {"scene", "uniform", "mitsuba"}, optional
    nodes : int, optional
        Quadrature nodes of a CMIS marginal.
    samples_per_pass : int, default 1
    compiled : bool, default True
        Use the compiled path loop where it covers the scene and method (else the numpy tracer,
        the reference; both give the same image to rounding).

    Unset options keep the method's :attr:`default_strategy` (:class:`WavelengthStrategy`), which
    also carries the method's weight function. Subclasses in ``baselines.spectral`` and
    ``estimators.spectral`` set it; this class has none.
    """

    name = "spectral_pt"
    version = "1"
    default_strategy: WavelengthStrategy | None = None
    reads_spectra = True        # irregular/regular/blackbody BSDF spectra come from the spectral view
    emitter_plugins = ProgressiveRenderer.emitter_plugins + ("envmap",)

    def __init__(self, *, wavelengths: int | None = None, draw: str | None = None, pdf: str | None = None,
                 nodes: int | None = None, samples_per_pass: int = 1, compiled: bool = True, **options):
        super().__init__(samples_per_pass=samples_per_pass, **options)
        self.compiled = bool(compiled)
        ds = self.default_strategy
        if ds is None:
            raise ValueError(f"{type(self).__name__} has no default_strategy: use a spectral method "
                             f"(baselines.spectral, estimators.spectral)")
        self.strategy = WavelengthStrategy(
            weight=ds.weight, weight_kernel=ds.weight_kernel,
            count=ds.count if wavelengths is None else int(wavelengths),
            draw=ds.draw if draw is None else draw,
            pdf=ds.pdf if pdf is None else pdf,
            nodes=ds.nodes if nodes is None else int(nodes))

    def prepare(self, scene, seed, timer):
        """The spectral view, and for the adaptive pdf the pilot's p(λ) (its own random stream;
        timed with the render, so its cost counts against an equal-time budget)."""
        view = spectral_view(scene)
        if self.strategy.pdf != "adaptive":
            return None
        with timer("pilot"):
            return adaptive_wavelength_pdf(scene, view, np.random.SeedSequence(entropy=int(seed),
                                                                               spawn_key=(2 ** 32 - 1,)),
                                           trace_numpy=trace_spectral)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        with timer("trace"):
            img, stats = render_spectral_pass(scene, self.strategy, rng_seed, spp=samples,
                                               compiled=self.compiled, sampler=state)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        return img
