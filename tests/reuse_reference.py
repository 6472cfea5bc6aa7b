"""Numpy reference of path reuse's pass 1 (``transport.path_reuse.pass1._trace_block``, compiled in
``transport.path_reuse.pass1_kernels``): the implementation the kernels replaced, operation for
operation, on the same counter-based uniforms (``pt_reference.lane_uniforms``; lane = the pixel's row
in its block, key depth ``k + 1`` at the prefix's ``k``-th vertex, ``d_x + 1`` at ``x``, ``d_x + 2``
at ``z``; dimensions 0–2 emitter sampling, 3–5 BSDF sampling, 6 Russian roulette) and with the suffix
beyond ``z`` traced by the numpy path loop of ``pt_reference`` on the same streams. Only the tests
use it (record-by-record comparison in tests/test_path_reuse.py).

Independent of the implementation it checks: the suffix streams, the suffix re-evaluation, the MIS
weight, the depth bound and the gather's argument checks and grid levels are written here again from
their definitions (the docstrings of ``transport.path_reuse``); BSDF values come from the numpy BSDFs
(``transport.bsdfs``, themselves tested against Mitsuba) through ``pt_reference``. Only the record
container (``ReuseVertices``) and the ray offset convention (``spawn_offset``) are shared."""
from __future__ import annotations

import numpy as np

import pt_reference as ref
from transport.path_reuse.records import ReuseVertices
from transport.rays import spawn_offset
from transport.textures import hit_texture

_GAMMA = np.uint64(0x9E3779B97F4A7C15)
#: Bounce limit of an unbounded path (``max_depth = -1``) and the cap of any larger ``max_depth``.
MAX_BOUNCES = 2 ** 16


def depth_bound(max_depth: int) -> int:
    """The bounce limit a scene's ``max_depth`` means: -1 (unbounded) and more than 2^16 give 2^16."""
    return MAX_BOUNCES if max_depth < 0 else min(int(max_depth), MAX_BOUNCES)


def power_heuristic(pdf_a, pdf_b):
    """Mitsuba's ``mis_weight`` (β = 2): ``p_a² / (p_a² + p_b²)``, 0 where both vanish."""
    a2, b2 = np.square(pdf_a), np.square(pdf_b)
    d = a2 + b2
    return np.divide(a2, d, out=np.zeros(np.broadcast(a2, b2).shape), where=d > 0)


def suffix_seed(seed_suffix, depth: int) -> np.uint64:
    """The stream of the suffix paths continued from ``z`` at ``depth``: the first 64-bit word of
    ``SeedSequence([seed_suffix, depth])``."""
    return np.random.SeedSequence([int(seed_suffix), int(depth)]).generate_state(1, np.uint64)[0]


def suffix_radiance(scene, rec, j, w_in):
    """Radiance leaving ``z_j`` towards ``w_in`` (unit, from ``z_j``) re-evaluated from the stored
    split ``f_z(ω, ω_nee) nee_w + f_z(ω, ω_2) cont_L``; 0 where there is no ``z`` or it is delta."""
    out = np.zeros((len(j), 3))
    ok = rec.z_hit[j] & ~rec.z_delta[j]
    jj = j[ok]
    if len(jj):
        ids, ns, w = rec.z_bsdf[jj], rec.z_ns[jj], w_in[ok]
        f_nee, _ = ref.eval_bsdf_world(scene, ids, ns, w, rec.nee_wo[jj])
        f_cont, _ = ref.eval_bsdf_world(scene, ids, ns, w, rec.cont_wo[jj])
        out[ok] = f_nee * rec.nee_w[jj] + f_cont * rec.cont_L[jj]
    return out


def lane_uniforms(seed, lanes, depths, dims) -> np.ndarray:
    """``pt_reference.lane_uniforms`` with one depth per lane."""
    lanes = np.asarray(lanes, np.uint64)
    depths = np.asarray(depths, np.int64) & 0xFFFFF
    idx = ((lanes << np.uint64(24)) | (depths.astype(np.uint64) << np.uint64(4)))[:, None] + np.asarray(dims, np.uint64)
    z = np.uint64(seed) + idx * _GAMMA
    z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * 2.0 ** -53


def _nee_split(scene, p, ng, ns, bsdf_ids, wi_world, u_sel, u2, smooth):
    """Next-event sample at surface points kept apart from the BSDF value: ``(nee_wo, nee_w, rays)``
    with ``nee_w = L_e G / p_light × w_MIS × V``."""
    n = len(p)
    nee_wo = np.tile([0.0, 0.0, 1.0], (n, 1))
    nee_w = np.zeros((n, 3))
    es = scene.emitter_set
    idx = np.flatnonzero(smooth)
    if len(es) == 0 or len(idx) == 0:
        return nee_wo, nee_w, 0
    p, ng, ns, ids, wi = p[idx], ng[idx], ns[idx], bsdf_ids[idx], wi_world[idx]
    ds = es.sample(p, u_sel[idx], u2[idx])
    f, pdf_b = ref.eval_bsdf_world(scene, ids, ns, wi, ds.wi)
    w = np.where(ds.delta, 1.0, power_heuristic(ds.pdf, pdf_b))
    weight = ds.weight * w[:, None]
    live = np.any(f * weight != 0, axis=1)
    li = np.flatnonzero(live)
    rays = len(li)
    if rays:
        pl, ngl, wl, dl = p[li], ng[li], ds.wi[li], ds.dist[li]
        finite = np.isfinite(dl)
        occl = np.zeros(len(li), bool)
        if finite.any():
            q = ds.q[li][finite]
            nq = ds.nq[li][finite]
            has_n = np.any(nq != 0, axis=1)
            q = np.where(has_n[:, None], spawn_offset(q, np.where(has_n[:, None], nq, 1.0), -wl[finite]), q)
            occl[finite] = scene.tracer.occluded_between(pl[finite], ngl[finite], q, None)
        if (~finite).any():
            o = spawn_offset(pl[~finite], ngl[~finite], wl[~finite])
            occl[~finite] = scene.tracer.occluded(o, wl[~finite], np.inf)
        weight[li[occl]] = 0.0
    weight[~live] = 0.0
    nee_wo[idx] = ds.wi
    nee_w[idx] = weight
    return nee_wo, nee_w, rays


def trace_block(scene, pixels, seed_seq):
    """Pass 1 for one block of pixels (numpy): :class:`ReuseVertices` rows."""
    seed, seed_suffix = seed_seq.generate_state(2, np.uint64)
    integ = scene.integrator
    max_depth = depth_bound(integ.max_depth)
    rr_depth = integ.rr_depth
    es = scene.emitter_set
    smooth_of = np.array([b.has_smooth for b in scene.bsdfs], bool)
    delta_of = np.array([b.has_delta for b in scene.bsdfs], bool)
    n = len(pixels)
    rec = ReuseVertices.empty(n)
    if max_depth == 0:
        return rec
    W = scene.camera.width
    u_cam = ref.lane_uniforms(seed, np.arange(n), 0, [0, 1])
    o, d, tmax = scene.camera.generate_rays(pixels % W + u_cam[:, 0], pixels // W + u_cam[:, 1])
    lane = np.arange(n)
    beta = np.ones((n, 3))
    eta = np.ones(n)
    plen = np.zeros(n)
    depth = 0
    eta_x = np.ones(n)
    while len(lane):
        hit = scene.tracer.intersect(o, d, tmax)
        tmax = None
        si = ref.surface_interaction(scene, hit)
        # hide_emitters (Mitsuba): camera rays pass through area emitters, no far limit after them.
        while depth == 0 and integ.hide_emitters and np.any(si.valid & (si.emitter >= 0)):
            k = np.flatnonzero(si.valid & (si.emitter >= 0))
            h2 = scene.tracer.intersect(spawn_offset(si.p[k], si.ng[k], d[k]), d[k], None)
            for f in ("t", "prim", "u", "v"):
                getattr(hit, f)[k] = getattr(h2, f)
            si = ref.surface_interaction(scene, hit)
        seg = np.where(si.valid, np.linalg.norm(si.p - (scene.camera.origin if depth == 0 else o), axis=1), 0.0)
        plen += seg
        if not (integ.hide_emitters and depth == 0):
            on_em = si.valid & (si.emitter >= 0)
            if on_em.any():
                k = np.flatnonzero(on_em)
                rec.L_pre[lane[k]] += beta[k] * es.eval_area(si.prim[k], -d[k], si.ns[k])
            if es.environment >= 0 and (~si.valid).any():
                k = np.flatnonzero(~si.valid)
                rec.L_pre[lane[k]] += beta[k] * es.eval_environment(d[k])
        can_go = si.valid & (depth + 1 < max_depth)
        smooth = can_go & smooth_of[np.where(si.valid, si.bsdf, 0)]
        # A texture scales everything leaving the vertex: folded into alpha at x, beta at a delta vertex.
        g = np.flatnonzero(can_go)
        beta = beta.copy()
        beta[g] *= hit_texture(scene, si.prim[g], hit.u[g], hit.v[g], si.bsdf[g])
        k = np.flatnonzero(smooth)
        if len(k):
            L = lane[k]
            rec.valid[L] = True
            rec.x[L], rec.n_s[L], rec.n_g[L] = si.p[k], si.ns[k], si.ng[k]
            rec.wo[L] = -d[k]
            rec.bsdf[L] = si.bsdf[k]
            rec.depth[L] = depth
            rec.alpha[L] = beta[k]
            rec.path_len[L] = plen[k]
            eta_x[L] = eta[k]
        k = np.flatnonzero(can_go & ~smooth)
        if not len(k):
            break
        u = lane_uniforms(seed, lane[k], np.full(len(k), depth + 1), [3, 4, 5, 6])
        wo_w, weight, pdf, bs_eta, bs_delta, valid = ref.sample_bsdf_world(
            scene, si.bsdf[k], si.ns[k], -d[k], u[:, 0], u[:, 1:3])
        b = beta[k] * weight
        e = eta[k] * bs_eta
        depth += 1
        b_max = b.max(axis=1)
        b, survive = ref.russian_roulette(b, b_max, e, u[:, 3], depth >= rr_depth)
        keep = valid & survive & (b_max > 0) & np.isfinite(b).all(axis=1)
        kk = np.flatnonzero(keep)
        lane, beta, eta, plen = lane[k[kk]], b[kk], e[kk], plen[k[kk]]
        d = wo_w[kk]
        o = spawn_offset(si.p[k[kk]], si.ng[k[kk]], d)

    xs = np.flatnonzero(rec.valid)
    if not len(xs):
        return rec
    X = rec.x[xs]
    Ng, Ns, Wo, B = rec.n_g[xs], rec.n_s[xs], rec.wo[xs], rec.bsdf[xs]
    u = lane_uniforms(seed, xs, rec.depth[xs] + 1, range(6))

    # ----- Next-event estimation at x, full weight -----
    direct, _ = ref.shade_nee(scene, X, Ng, Ns, B, Wo, u[:, 0], u[:, 1:3], mis=False)
    rec.direct[xs] = direct

    # ----- Continuation at x (no Russian roulette) -----
    wi, weight, pdf, bs_eta, bs_delta, valid = ref.sample_bsdf_world(scene, B, Ns, Wo, u[:, 3], u[:, 4:6])
    ok = valid & (pdf > 0) & np.isfinite(weight).all(axis=1) & np.any(weight > 0, axis=1)
    rec.wi[xs] = np.where(ok[:, None], wi, rec.wi[xs])
    rec.pdf_wi[xs] = np.where(ok, pdf, 0.0)
    rec.wi_delta[xs] = ok & bs_delta
    rec.f_wi[xs] = np.where(ok[:, None], weight * pdf[:, None], 0.0)
    c = xs[ok]
    if not len(c):
        return rec
    beta_z = rec.alpha[c] * weight[ok]
    eta_z = eta_x[c] * bs_eta[ok]
    oz = spawn_offset(rec.x[c], rec.n_g[c], rec.wi[c])
    hit = scene.tracer.intersect(oz, rec.wi[c])
    si = ref.surface_interaction(scene, hit)
    rec.t[c] = np.where(si.valid, np.linalg.norm(si.p - rec.x[c], axis=1), np.inf)
    zc = c[si.valid]
    zi = np.flatnonzero(si.valid)
    rec.z_hit[zc] = True
    rec.z[zc], rec.z_ns[zc], rec.z_ng[zc] = si.p[zi], si.ns[zi], si.ng[zi]
    rec.z_bsdf[zc] = si.bsdf[zi]
    rec.z_delta[zc] = delta_of[si.bsdf[zi]]
    # A delta lobe at x (NEE at x cannot sample it): z's emission, or the environment, full weight.
    dl = rec.wi_delta[c]
    k = np.flatnonzero(dl & si.valid & (si.emitter >= 0))
    if len(k):
        rec.L_pre[c[k]] += beta_z[k] * es.eval_area(si.prim[k], -rec.wi[c[k]], si.ns[k])
    k = np.flatnonzero(dl & ~si.valid)
    if es.environment >= 0 and len(k):
        rec.L_pre[c[k]] += beta_z[k] * es.eval_environment(rec.wi[c[k]])
    go = rec.depth[zc] + 2 < max_depth
    zc, zi = zc[go], zi[go]
    if not len(zc):
        return rec
    Pz, Ngz, Nsz, Bz = si.p[zi], si.ng[zi], si.ns[zi], si.bsdf[zi]
    w_in = -rec.wi[zc]
    uz = lane_uniforms(seed, zc, rec.depth[zc] + 2, range(7))
    tex_z = hit_texture(scene, si.prim[zi], hit.u[zi], hit.v[zi], Bz)   # scales z's outgoing terms

    # ----- Emitter sampling at z (kept apart from z's BSDF value) -----
    nee_wo, nee_w, _ = _nee_split(scene, Pz, Ngz, Nsz, Bz, w_in, uz[:, 0], uz[:, 1:3], smooth_of[Bz])
    nee_w = nee_w * tex_z
    rec.nee_wo[zc], rec.nee_w[zc] = nee_wo, nee_w

    # ----- BSDF sampling at z, Russian roulette as Mitsuba, then the rest of the path -----
    wo2, w2, pdf2, eta2, delta2, valid2 = ref.sample_bsdf_world(scene, Bz, Nsz, w_in, uz[:, 3], uz[:, 4:6])
    w2 = w2 * tex_z
    b_full = beta_z[np.searchsorted(c, zc)] * w2
    e_full = eta_z[np.searchsorted(c, zc)] * eta2
    depth_after = rec.depth[zc] + 2
    b_max = b_full.max(axis=1)
    q = np.where(depth_after >= rr_depth, np.minimum(b_max * e_full * e_full, 0.95), 1.0)
    survive = (uz[:, 6] < q) & valid2 & (pdf2 > 0) & (b_max > 0) & np.isfinite(w2).all(axis=1)
    s_idx = np.flatnonzero(survive)
    L_arr = np.zeros((len(zc), 3))
    if len(s_idx):
        m = b_max[s_idx] / q[s_idx]
        o2 = spawn_offset(Pz[s_idx], Ngz[s_idx], wo2[s_idx])
        for dep in np.unique(depth_after[s_idx]):
            sel = depth_after[s_idx] == dep
            g = s_idx[sel]
            gm = m[sel]
            Lg = ref.trace_paths(scene, o2[sel], wo2[g], None, beta0=np.repeat(gm[:, None], 3, axis=1),
                                 depth0=int(dep), prev_p=Pz[g], prev_pdf=pdf2[g], prev_delta=delta2[g],
                                 eta0=e_full[g], seed=suffix_seed(seed_suffix, int(dep)))
            L_arr[g] = Lg / gm[:, None]
    inv = np.zeros(len(zc))
    inv[s_idx] = 1.0 / (pdf2[s_idx] * q[s_idx])
    rec.cont_wo[zc] = np.where(survive[:, None], wo2, rec.cont_wo[zc])
    rec.cont_L[zc] = L_arr * inv[:, None] * tex_z
    smooth_z = ~rec.z_delta[zc]
    if smooth_z.any():
        rec.L_hat[zc[smooth_z]] = suffix_radiance(scene, rec, zc[smooth_z], w_in[smooth_z])
    if (~smooth_z).any():
        dz = np.flatnonzero(~smooth_z)
        f_nee, _ = ref.eval_bsdf_world(scene, Bz[dz], Nsz[dz], w_in[dz], nee_wo[dz])
        rr = np.where(survive[dz], 1.0 / q[dz], 0.0)
        rec.L_hat[zc[dz]] = f_nee * nee_w[dz] + w2[dz] * L_arr[dz] * rr[:, None]
    return rec


def build_clusters_numpy(x: np.ndarray, valid: np.ndarray, radius: np.ndarray, *, cap: int,
                         rng: np.random.Generator, key: np.ndarray | None = None) -> np.ndarray:
    """:func:`transport.path_reuse.records.build_clusters` in numpy, as it was before its compiled
    cells and groups (``transport.path_reuse.cluster_kernels``): same arguments, checks, grid levels
    and random draws, so both must give the same groups (tests/test_path_reuse.py)."""
    if cap < 1:
        raise ValueError(f'"max_neighbours" must be >= 1, got {cap}')
    x = np.asarray(x, np.float64)
    valid = np.asarray(valid, bool)
    radius = np.broadcast_to(np.asarray(radius, np.float64), (len(x),))
    rows = np.flatnonzero(valid)
    r = radius[rows]
    if not np.all(np.isfinite(r) & (r >= 0)):
        raise ValueError("gather radius must be finite and >= 0")
    if len(rows) == 0:
        return np.zeros((0, cap), np.int64)
    # Grid levels: a cell edge 2^level with level = round(log2(2 r)); r = 0 records stay alone.
    alone = r <= 0
    level = np.where(alone, 0, np.round(np.log2(np.where(alone, 1.0, 2.0 * r)))).astype(np.int64)
    h = np.exp2(level.astype(np.float64))
    levels = np.unique(level)
    jitter = rng.random((len(levels), 3))
    jit = jitter[np.searchsorted(levels, level)] * h[:, None]
    cell = np.floor((x[rows] + jit) / h[:, None]).astype(np.int64)
    extra = np.zeros(len(rows), np.int64) if key is None else np.asarray(key, np.int64)[rows]
    # Singletons where r = 0: a unique cell per record.
    cell[alone] = np.stack([np.arange(len(rows))[alone], np.full(alone.sum(), -7), np.zeros(alone.sum(), np.int64)], 1)
    # Clusters = runs of equal (alone, key, level, cell) in a random order within each run: one
    # int64 per record when the fields fit in its bits (the usual case), else a lexsort.
    fields = (alone.astype(np.int64), extra, level, cell[:, 0], cell[:, 1], cell[:, 2])
    bits = (1, 9, 8, 15, 15, 15)
    packed = np.zeros(len(rows), np.int64)
    fits = True
    for f, b in zip(fields, bits):
        lo_f = f.min()
        fits = fits and int(f.max() - lo_f) < (1 << b)
        packed = (packed << b) | (f - lo_f)
    new = np.ones(len(rows), bool)
    if fits:
        perm = rng.permutation(len(rows))
        order = perm[np.argsort(packed[perm], kind="stable")]
        ps = packed[order]
        new[1:] = ps[1:] != ps[:-1]
    else:
        order = np.lexsort((rng.random(len(rows)), cell[:, 2], cell[:, 1], cell[:, 0], level, extra, alone))
        k_sorted = np.stack([f[order] for f in fields], 1)
        new[1:] = np.any(k_sorted[1:] != k_sorted[:-1], axis=1)
    start = np.maximum.accumulate(np.where(new, np.arange(len(rows)), 0))
    rank = np.arange(len(rows)) - start
    gnew = new | (rank % cap == 0)
    gid = np.cumsum(gnew) - 1
    slot = rank % cap
    M = np.full((int(gid[-1]) + 1, cap), -1, np.int64)
    M[gid, slot] = rows[order]
    return M


def psf_ball_mean_numpy(x, valid, radius, c, *, filt, key=None, normals=None, min_cos=-np.inf, block=256):
    """Path space filtering's full-ball mean by brute force (``baselines.path_space_filtering_kernels.ball_mean``):
    for each valid query with ``filt[i]`` and ``r_i > 0`` the mean of ``c_j`` over every valid
    ``j`` with ``‖x_j − x_i‖ < r_i``, ``filt[j]`` and the mask (the query always counted); other
    valid queries keep ``c_i``. Returns ``(mean (n, 3), count (n,))``."""
    x = np.asarray(x, np.float64)
    n = len(x)
    radius = np.broadcast_to(np.asarray(radius, np.float64), (n,))
    valid = np.asarray(valid, bool)
    filt = np.asarray(filt, bool) & valid
    out = np.zeros((n, 3))
    count = np.zeros(n, np.int64)
    rows = np.flatnonzero(valid)
    own = rows[~filt[rows] | (radius[rows] <= 0)]
    out[own], count[own] = c[own], 1
    q_all = rows[filt[rows] & (radius[rows] > 0)]
    cand = np.flatnonzero(filt)
    for a in range(0, len(q_all), block):
        q = q_all[a:a + block]
        d2 = ((x[q][:, None, :] - x[cand][None, :, :]) ** 2).sum(-1)
        ok = d2 < radius[q][:, None] ** 2
        if key is not None:
            ok &= key[q][:, None] == key[cand][None, :]
        if normals is not None:
            ok &= normals[q] @ normals[cand].T >= min_cos
        ok |= q[:, None] == cand[None, :]
        count[q] = ok.sum(1)
        out[q] = (ok.astype(np.float64) @ c[cand]) / count[q][:, None]
    return out, count
