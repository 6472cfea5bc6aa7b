"""Pass 1 of path reuse: one camera path per pixel, split at its first non-specular vertex into a
:class:`~transport.path_reuse.records.ReuseVertices` record; and the world-space BSDF adapter
(:class:`SceneBSDF`) the pass-2 estimators evaluate through.
"""
from __future__ import annotations

from dataclasses import fields

import numpy as np

from ..integrator import skip_area_emitters
from .records import ReuseVertices

__all__ = ["SceneBSDF", "TRANSMISSIVE_PLUGINS", "trace_reuse_pass"]

#: Mitsuba plugin names of BSDFs that transmit: at a suffix vertex ``z`` with one of these the
#: suffix may continue on either side of the surface, so SMIS weights every prefix in ``S_i``
#: whichever side it lies on (``SceneBSDF.transmits``). Add a transmissive plugin here.
TRANSMISSIVE_PLUGINS = frozenset({"dielectric", "thindielectric", "roughdielectric"})


class SceneBSDF:
    """World-space BSDF adapter over ``scene.bsdfs`` for the reuse estimators.

    ``eval_pdf(ids, n_s, w_in, w_out) -> (f·|cos θ_out|, pdf)`` with ``w_in`` towards the viewer;
    ``pdf(...)`` the BSDF-sampling pdf only. Delta components evaluate to 0.
    """

    def __init__(self, scene):
        from ..integrator import eval_bsdf_world
        self._eval = eval_bsdf_world
        self.scene = scene
        self.pdf_kinds = np.array([_pdf_kind(b) for b in scene.bsdfs], np.int8)
        # Reflectance of the cosine-only BSDFs (zeros elsewhere).
        self._albedo = np.zeros((len(scene.bsdfs), 3))
        for i, (b, k) in enumerate(zip(scene.bsdfs, self.pdf_kinds)):
            if k == 1:
                self._albedo[i] = b._colour("reflectance")
            elif k == 2:
                self._albedo[i] = b.front._colour("reflectance")
        from ..bsdf_kernels import pack_bsdfs
        #: The path tracer's packed BSDFs for pass 2's kernels (None: the numpy path, the reference).
        self.kernel_table = pack_bsdfs(scene.bsdfs)
        self.kernel_albedo = self._albedo
        #: Per BSDF id: it transmits (``TRANSMISSIVE_PLUGINS``), so no side rule at ``z``.
        self.transmits = np.array([b.plugin in TRANSMISSIVE_PLUGINS for b in scene.bsdfs], np.bool_)

    def eval_pdf(self, ids, n_s, w_in, w_out):
        ids = np.asarray(ids)
        if self.pdf_kinds is None or not len(ids):
            return self._eval(self.scene, ids, n_s, w_in, w_out)
        kind = self.pdf_kinds[ids]
        fast = kind != 0
        if not fast.any():
            return self._eval(self.scene, ids, n_s, w_in, w_out)
        # Diffuse / two-sided diffuse in world space: f·|cos θo| = R/π |cos θo|, pdf = |cos θo|/π.
        f = np.zeros((len(ids), 3))
        pdf = np.zeros(len(ids))
        ci = np.einsum("ij,ij->i", n_s, w_in)
        co = np.einsum("ij,ij->i", n_s, w_out)
        ok = np.where(kind == 1, (ci > 0) & (co > 0), ci * co > 0) & fast
        pdf[ok] = np.abs(co[ok]) / np.pi
        f[ok] = self._albedo[ids[ok]] * pdf[ok][:, None]
        if (~fast).any():
            g = np.flatnonzero(~fast)
            f[g], pdf[g] = self._eval(self.scene, ids[g], n_s[g], w_in[g], w_out[g])
        return f, pdf

    def pdf(self, ids, n_s, w_in, w_out):
        return self._eval(self.scene, ids, n_s, w_in, w_out)[1]

    def pdf_local(self, bsdf_id: int, wi_local, wo_local):
        """BSDF-sampling pdf of one BSDF for local-frame direction pairs (0 for delta-only BSDFs)."""
        b = self.scene.bsdfs[bsdf_id]
        if not b.has_smooth:
            return np.zeros(len(wi_local))
        return b.pdf(wi_local, wo_local)

    def albedo(self, ids, n_s, w_in):
        """Directional albedo of each lane's BSDF for the viewer direction ``w_in`` (n, 3)."""
        from ..sampling import build_frame, to_local
        from ..integrator import _group_by_bsdf
        s, t = build_frame(n_s)
        wl = to_local(w_in, s, t, n_s)
        out = np.zeros((len(ids), 3))
        for b, lanes in _group_by_bsdf(np.asarray(ids)):
            out[lanes] = self.scene.bsdfs[b].albedo(wl[lanes])
        return out


def _pdf_kind(b) -> int:
    """1: one-sided diffuse (pdf = cos θo/π where cos θi, cos θo > 0); 2: two-sided diffuse
    (|cos θo|/π where cos θi cos θo > 0); 0: anything else (evaluated in the local frame)."""
    from ..bsdfs import Diffuse, TwoSided
    if type(b) is Diffuse:
        return 1
    if (type(b) is TwoSided and type(b.front) is Diffuse and type(b.back) is Diffuse
            and np.array_equal(b.front._colour("reflectance"), b.back._colour("reflectance"))):
        return 2
    return 0


def _trace_block(scene, pixels, seed_seq, out=None):
    """Pass 1 for one block of pixels: ``(records, stats)``; with ``out`` (all-invalid rows of the
    pass's records, e.g. :meth:`ReuseVertices.rows`) the records are written there and ``None`` is
    returned in their place.

    Per-lane work is compiled (``transport.path_reuse.pass1_kernels``; their docstring gives the
    random-number layout); Python only calls Embree between the kernels, and ``trace_paths`` for the
    suffix beyond ``z`` (one call per depth of ``z``: its kernels take one depth per call).
    tests/reuse_reference.py is the numpy version with the same numbers."""
    from . import pass1_kernels as K
    from ..integrator import _FAR_MAX, PathStats, path_depth_bound, trace_paths
    from ..kernels_pt import k_camera_rays, k_shadow_add
    from ..sampling_kernels import lane_uniforms

    integ = scene.integrator
    max_depth = path_depth_bound(integ.max_depth)  # -1: unbounded, up to the hard bound
    rr_depth = integ.rr_depth
    ks = scene.kernel_data
    tracer = scene.tracer
    n = len(pixels)
    rec = ReuseVertices.empty(n) if out is None else out
    ret = rec if out is None else None
    stats = PathStats()
    if max_depth == 0 or n == 0:
        return ret, stats
    seed, seed_suffix = seed_seq.generate_state(2, np.uint64)

    # ----- Camera prefix: through delta bounces to the first smooth vertex x -----
    o, d, tmax = k_camera_rays(scene.camera, pixels, lane_uniforms(seed, 0, n, 0, 0), lane_uniforms(seed, 0, n, 0, 1))
    lane = np.arange(n, dtype=np.int64)
    o64 = o
    o32, d32 = o.astype(np.float32), d.astype(np.float32)
    beta, eta, plen = np.ones((n, 3)), np.ones(n), np.zeros(n)
    eta_x = np.ones(n)
    cam_o = np.asarray(scene.camera.origin, np.float64)
    R = (rec.valid, rec.x, rec.n_s, rec.n_g, rec.wo, rec.bsdf, rec.depth, rec.path_len, rec.alpha, rec.L_pre)
    far = np.minimum(tmax, _FAR_MAX).astype(np.float32)
    m, depth = n, 0
    while m:
        prim, hu, hv = tracer.intersect_raw(o32[:m], d32[:m], far)
        far = None
        stats.rays += m
        if depth == 0 and integ.hide_emitters:
            prim, hu, hv = skip_area_emitters(ks.G, tracer, d[:m], prim, hu, hv, stats)
        count_emission = not (integ.hide_emitters and depth == 0)
        m, bad = K.k_prefix(ks.G, ks.E, ks.B, ks.X, m, prim, hu, hv, seed, depth, rr_depth, count_emission,
                            depth + 1 < max_depth, cam_o, lane, d, o64, beta, eta, plen, o32, d32, R, eta_x)
        stats.invalid += bad
        depth += 1
    if not rec.valid.any():
        return ret, stats

    # ----- At x: NEE with full weight (the suffix excludes emission at z), the continuation -----
    so32, sd32, sfar = np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), np.empty(n, np.float32)
    slane, sc = np.empty(n, np.int64), np.empty((n, 3))
    zlane, zo32, zd32 = np.empty(n, np.int64), np.empty((n, 3), np.float32), np.empty((n, 3), np.float32)
    beta_z, eta_z = np.empty((n, 3)), np.empty(n)
    n_sh, n_z = K.k_at_x(ks.E, ks.B, n, seed, (rec.valid, rec.x, rec.n_s, rec.n_g, rec.wo, rec.bsdf, rec.depth,
                                                rec.alpha, rec.wi, rec.pdf_wi, rec.wi_delta, rec.f_wi),
                         eta_x, so32, sd32, sfar, slane, sc, zlane, zo32, zd32, beta_z, eta_z)
    if n_sh:
        k_shadow_add(rec.direct, n_sh, tracer.occluded_raw(so32[:n_sh], sd32[:n_sh], sfar[:n_sh]), slane, sc)
        stats.rays += n_sh
    if not n_z:
        return ret, stats
    prim, hu, hv = tracer.intersect_raw(zo32[:n_z], zd32[:n_z])
    stats.rays += n_z

    # ----- At z: the record's z, emitter sampling kept apart from z's BSDF, BSDF sampling, RR -----
    S = (np.zeros(n, bool), np.zeros((n, 3)), np.zeros(n), np.zeros(n), np.ones((n, 3)))
    c_lane, co32, cd32, c_d = np.empty(n, np.int64), np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), \
        np.empty((n, 3))
    c_beta, c_eta, c_prev_p = np.empty((n, 3)), np.empty(n), np.empty((n, 3))
    c_prev_pdf, c_prev_delta, c_depth = np.empty(n), np.empty(n, bool), np.empty(n, np.int64)
    n_sh, n_c, bad = K.k_at_z(ks.G, ks.E, ks.B, ks.X, _delta_of(scene), n_z, prim, hu, hv, seed, max_depth, rr_depth,
                              zlane, beta_z, eta_z,
                              (rec.x, rec.depth, rec.wi, rec.t, rec.z_hit, rec.z, rec.z_ns, rec.z_ng, rec.z_bsdf,
                               rec.z_delta, rec.nee_wo, rec.nee_w, rec.cont_wo, rec.wi_delta, rec.L_pre), S,
                              so32, sd32, sfar, slane, co32, cd32, c_d, c_lane, c_beta, c_eta, c_prev_p, c_prev_pdf,
                              c_prev_delta, c_depth)
    stats.invalid += bad
    if n_sh:
        K.k_occluded_zero(rec.nee_w, n_sh, tracer.occluded_raw(so32[:n_sh], sd32[:n_sh], sfar[:n_sh]), slane)
        stats.rays += n_sh

    # ----- The rest of the suffix (Mitsuba's path loop), one call per depth of z -----
    L_cont = np.zeros((n, 3))
    if n_c:
        deps = c_depth[:n_c]
        for dep in np.unique(deps):
            g = np.flatnonzero(deps == dep)
            grey = c_beta[g, 0]
            # (origins: trace_paths only hands them to Embree in float32, so these are exact)
            Lg = trace_paths(scene, co32[g].astype(np.float64), c_d[g], None, beta0=c_beta[g], depth0=int(dep),
                             prev_p=c_prev_p[g], prev_pdf=c_prev_pdf[g], prev_delta=c_prev_delta[g], eta0=c_eta[g],
                             stats=stats, seed=_suffix_seed(seed_suffix, int(dep)))
            L_cont[c_lane[g]] = Lg / grey[:, None]
    K.k_finish(ks.B, n, (rec.wi, rec.z_ns, rec.z_bsdf, rec.z_delta, rec.nee_wo, rec.nee_w, rec.cont_wo, rec.cont_L,
                         rec.L_hat), S, L_cont)
    return ret, stats


def _suffix_seed(seed_suffix, depth: int) -> np.uint64:
    """The stream of the suffix paths continued from ``z`` at ``depth`` (one ``trace_paths`` call):
    hashed, so that the calls of one block (one per depth of ``z``) draw unrelated numbers although
    their lanes are renumbered from 0 (stream positions are linear in lane and depth)."""
    return np.random.SeedSequence([int(seed_suffix), int(depth)]).generate_state(1, np.uint64)[0]


def _delta_of(scene) -> np.ndarray:
    return np.array([b.has_delta for b in scene.bsdfs], np.bool_)


def trace_reuse_pass(scene, seed_seq: np.random.SeedSequence, *, block: int = 16384,
                     film_offsets: np.ndarray | None = None):
    """Pass 1: one path per pixel; returns ``(ReuseVertices (W·H rows, row-major), PathStats)``.
    With ``film_offsets`` (``(W·H, 2)``), each pixel's camera-ray offset in ``[0, 1)²`` is written
    there (uniforms 0 and 1 of depth 0 of its lane in its block's stream), for splatting.

    Pixel blocks get independent child streams (``seed_seq.spawn``) and run on
    :func:`transport.parallel.run_blocks` (threads or forked workers), so the records do not depend
    on the schedule. In one process (serial or threads) each block writes its rows of the pass's
    records in place; forked workers return theirs and the parent copies them in.
    """
    from ..integrator import PathStats, warm_up
    from ..parallel import default_mode, default_workers, run_blocks
    n_pix = scene.camera.width * scene.camera.height
    starts = list(range(0, n_pix, block))
    children = seed_seq.spawn(len(starts))
    warm_up(scene)  # tables, Embree scene and the path kernels exist before workers fork
    workers, mode = default_workers(), default_mode(prefer="threads")
    in_place = workers == 1 or mode == "threads" or len(starts) <= 1
    rec = ReuseVertices.empty(n_pix)
    spans = [(a, min(a + block, n_pix)) for a in starts]
    results = run_blocks(scene, _trace_block,
                         [(np.arange(a, b), ss, rec.rows(a, b) if in_place else None)
                          for (a, b), ss in zip(spans, children)], workers=workers, mode=mode)
    stats = PathStats()
    for (a, b), (part, st) in zip(spans, results):
        if part is not None:
            for f in fields(ReuseVertices):
                getattr(rec, f.name)[a:b] = getattr(part, f.name)
        stats.add(st)
    if film_offsets is not None:
        from ..sampling_kernels import lane_uniforms
        for (a, b), ss in zip(spans, children):
            seed = ss.generate_state(2, np.uint64)[0]        # _trace_block's stream
            film_offsets[a:b, 0] = lane_uniforms(seed, 0, b - a, 0, 0)
            film_offsets[a:b, 1] = lane_uniforms(seed, 0, b - a, 0, 1)
    rec.check()
    return rec, stats
