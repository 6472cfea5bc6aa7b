"""Shared machinery of the path-reuse application (paper §4, ``../shared/paper/NOTES.md`` §4).

Pass 1 traces one camera path per pixel and stores, at its first non-specular vertex ``x``, a
:class:`ReuseVertices` record (struct of arrays, one row per pixel). Pass 2 gathers, for every
query vertex ``x_i``, a capped set of neighbouring records ``S_i`` (:func:`gather_neighbours`) and
combines their suffixes: SMIS (``estimators.path_reuse``) or Keller et al.'s path space filtering
(``baselines.path_space_filtering``). Both import this module; it imports neither.

The path split (eq. 13): a camera path ``x̄ = ȳ z̄`` with prefix ``ȳ`` ending at ``x`` and
suffix ``z̄`` starting at the first vertex ``z`` hit by the continuation ray from ``x``. The
record keeps everything needed to re-evaluate a suffix for a *different* prefix:

* ``L_pre``   — pixel contribution of emission seen before and at ``x`` (camera throughput included);
* ``direct``  — radiance leaving ``x`` towards the camera by next-event estimation **without MIS**
  (full weight), so the suffix part must exclude emission at ``z``;
* ``wi, pdf_wi, t`` — the sampled continuation direction, its solid-angle pdf
  ``p_σ(x; ω_o → ω_i)`` and the distance to ``z``;
* ``z_*``     — the first suffix vertex; ``L_hat`` is the radiance leaving ``z`` towards ``x``
  estimated by the rest of the path, excluding emission at ``z``. It is stored split as

      L̂ = f_z(ω_zx, ω_nee) · nee_w + f_z(ω_zx, ω_2) · cont_L,

  where ``f_z(ω_in, ω_out)`` is the BSDF at ``z`` times ``|cos θ_out|`` (Mitsuba's ``eval``),
  ``nee_w`` the MIS-weighted ``L_e G / p_light`` of z's next-event sample and ``cont_L`` the
  radiance arriving at ``z`` along the continuation ``ω_2`` divided by its pdf (and the Russian
  roulette survival probability). Re-evaluating ``f_z`` for a new incoming direction gives the
  suffix value seen from another prefix (the exact SMIS variant).

The scene's integrator settings mean what they mean in Mitsuba's ``path``: ``max_depth`` 0 renders
black, 1 only the emitters seen directly (no record), ``k`` allows ``k`` vertices; with
``hide_emitters`` camera rays pass through area emitters (and the environment is not seen);
Russian roulette follows ``rr_depth`` at delta prefix vertices, at ``z`` and beyond, but not at
``x``, whose suffix every neighbour may reuse (that changes the variance only).
"""
from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

__all__ = ["ReuseVertices", "NeighbourMask", "footprint_radius", "gather_neighbours", "build_clusters",
           "rows_from_groups",
           "progressive_radius",
           "suffix_radiance", "trace_reuse_pass", "SceneBSDF", "PathReuseRenderer"]


@dataclass
class ReuseVertices:
    """Pass-1 records, one row per pixel (struct of float64/int arrays).

    Attributes
    ----------
    valid : (n,) bool
        The camera path reached a non-specular surface vertex ``x``.
    x, n_s, n_g : (n, 3)
        Position, shading normal and geometric normal of ``x``.
    wo : (n, 3)
        Unit direction from ``x`` towards the camera (ω_o).
    bsdf : (n,) int
        BSDF index of ``x``.
    depth : (n,) int
        Bounces before ``x`` (0 when ``x`` is the camera ray's first hit).
    path_len : (n,)
        Camera-path length from the eye to ``x`` (for the pixel-footprint radius).
    alpha : (n, 3)
        Camera throughput α = f_e(ȳ)/p(ȳ) up to ``x`` (delta bounces included).
    L_pre : (n, 3)
        Pixel contribution of emission seen before and at ``x`` (α included).
    direct : (n, 3)
        Radiance leaving ``x`` towards the camera by NEE without MIS (α not included).
    wi : (n, 3)
        Sampled continuation direction ω_i at ``x``.
    pdf_wi : (n,)
        Its solid-angle pdf p_σ(x; ω_o → ω_i) (0 where the sample failed; the lobe probability
        where ``wi_delta``).
    wi_delta : (n,) bool
        The continuation was sampled from a delta lobe of ``x``'s BSDF (e.g. plastic's coating):
        such a suffix is used only by its own pixel.
    f_wi : (n, 3)
        BSDF at ``x`` times ``|n_s·ω_i|`` for the continuation.
    t : (n,)
        Distance from ``x`` to ``z`` (inf on a miss).
    z_hit : (n,) bool
        The continuation hit a surface (and the path may go on there).
    z, z_ns, z_ng : (n, 3)
        First suffix vertex, its shading and geometric normal.
    z_bsdf : (n,) int
    z_delta : (n,) bool
        The BSDF at ``z`` has a delta lobe (its suffix cannot be re-evaluated).
    nee_wo, nee_w : (n, 3)
        Next-event direction at ``z`` and its weight (see the module docstring).
    cont_wo, cont_L : (n, 3)
        Continuation direction at ``z`` and the arriving radiance over its pdf.
    L_hat : (n, 3)
        Radiance leaving ``z`` towards ``x`` (emission at ``z`` excluded); 0 where ``~z_hit``.
    """

    valid: np.ndarray
    x: np.ndarray
    n_s: np.ndarray
    n_g: np.ndarray
    wo: np.ndarray
    bsdf: np.ndarray
    depth: np.ndarray
    path_len: np.ndarray
    alpha: np.ndarray
    L_pre: np.ndarray
    direct: np.ndarray
    wi: np.ndarray
    pdf_wi: np.ndarray
    wi_delta: np.ndarray
    f_wi: np.ndarray
    t: np.ndarray
    z_hit: np.ndarray
    z: np.ndarray
    z_ns: np.ndarray
    z_ng: np.ndarray
    z_bsdf: np.ndarray
    z_delta: np.ndarray
    nee_wo: np.ndarray
    nee_w: np.ndarray
    cont_wo: np.ndarray
    cont_L: np.ndarray
    L_hat: np.ndarray

    def __len__(self) -> int:
        return len(self.valid)

    @classmethod
    def empty(cls, n: int) -> "ReuseVertices":
        """All-invalid records (zeros; normals +z; t = inf) for ``n`` pixels."""
        v3 = lambda: np.zeros((n, 3))  # noqa: E731
        nz = np.tile([0.0, 0.0, 1.0], (n, 1))
        return cls(valid=np.zeros(n, bool), x=v3(), n_s=nz.copy(), n_g=nz.copy(), wo=nz.copy(),
                   bsdf=np.zeros(n, np.int64), depth=np.zeros(n, np.int64), path_len=np.zeros(n),
                   alpha=v3(), L_pre=v3(), direct=v3(), wi=nz.copy(), pdf_wi=np.zeros(n),
                   wi_delta=np.zeros(n, bool), f_wi=v3(), t=np.full(n, np.inf), z_hit=np.zeros(n, bool), z=v3(),
                   z_ns=nz.copy(), z_ng=nz.copy(), z_bsdf=np.zeros(n, np.int64),
                   z_delta=np.zeros(n, bool), nee_wo=nz.copy(), nee_w=v3(), cont_wo=nz.copy(),
                   cont_L=v3(), L_hat=v3())

    def rows(self, a: int, b: int) -> "ReuseVertices":
        """Rows ``a .. b − 1`` as views (writing to them writes to these records)."""
        return ReuseVertices(**{f.name: getattr(self, f.name)[a:b] for f in fields(self)})

    def check(self) -> None:
        """Raise ``ValueError`` naming the first field whose length differs from ``valid``'s."""
        n = len(self.valid)
        for f in fields(self):
            a = getattr(self, f.name)
            if len(a) != n:
                raise ValueError(f"ReuseVertices.{f.name} has {len(a)} rows, expected {n}")

    def pt_indirect(self) -> np.ndarray:
        """The path tracer's own indirect estimate ``f_s(x; ω_o, ω_i)|cos| L̂ / p_σ(ω_i)`` (n, 3)."""
        ok = self.valid & (self.pdf_wi > 0)
        safe = np.where(ok, self.pdf_wi, 1.0)
        return np.where(ok[:, None], self.f_wi * self.L_hat / safe[:, None], 0.0)

    def pt_pixels(self) -> np.ndarray:
        """Plain path-tracing pixel values ``L_pre + α (direct + indirect)`` (n, 3)."""
        inner = np.where(self.valid[:, None], self.direct + self.pt_indirect(), 0.0)
        return self.L_pre + self.alpha * inner


def suffix_radiance(rec: ReuseVertices, j: np.ndarray, w_in: np.ndarray, eval_bsdf) -> np.ndarray:
    """Re-evaluate suffix ``j``'s radiance leaving ``z_j`` towards the direction ``w_in``.

    ``R_j(ω) = f_z(ω, ω_nee) nee_w + f_z(ω, ω_2) cont_L`` with the true BSDF at ``z_j`` for the
    new incoming direction ``ω`` (unit, pointing away from ``z_j``, towards the new prefix end).

    Parameters
    ----------
    rec : ReuseVertices
    j : (m,) int
        Record rows.
    w_in : (m, 3)
        Unit directions from ``z_j`` towards the new query vertex.
    eval_bsdf : callable
        ``eval_bsdf(bsdf_ids, n_s, w_in, w_out) -> (f·|cos θ_out| (m, 3), pdf (m,))``.

    Returns
    -------
    (m, 3) float64; 0 where ``~z_hit`` or ``z_delta`` (delta suffix BSDFs cannot be re-evaluated).
    """
    ok = rec.z_hit[j] & ~rec.z_delta[j]
    out = np.zeros((len(j), 3))
    if not ok.any():
        return out
    jj = j[ok]
    ids, ns, wv = rec.z_bsdf[jj], rec.z_ns[jj], w_in[ok]
    f_nee, _ = eval_bsdf(ids, ns, wv, rec.nee_wo[jj])
    f_cont, _ = eval_bsdf(ids, ns, wv, rec.cont_wo[jj])
    out[ok] = f_nee * rec.nee_w[jj] + f_cont * rec.cont_L[jj]
    return out


# ---------------------------------------------------------------------------------------------
# Neighbourhoods
# ---------------------------------------------------------------------------------------------

def footprint_radius(path_len: np.ndarray, *, width: int, x_fov_deg: float, pixels: float) -> np.ndarray:
    """World-space radius equal to ``pixels`` pixels of screen space at distance ``path_len``.

    One pixel at distance ``d`` along the view ray covers ``d · 2 tan(fov_x/2) / width`` (the
    foreshortening of the surface is ignored, as in the paper's "6 pixels in screen space").
    """
    if pixels < 0:
        raise ValueError(f'"radius_px" must be >= 0, got {pixels}')
    return pixels * np.asarray(path_len, np.float64) * 2.0 * np.tan(np.radians(x_fov_deg) / 2.0) / width


def progressive_radius(r0: np.ndarray, pass_index: int, alpha: float) -> np.ndarray:
    """``r_k = r_0 k^(−α)`` for the 1-based pass number ``k = pass_index + 1`` (Keller et al.)."""
    if not 0.0 <= alpha < 1.0:
        raise ValueError(f'"radius_alpha" must be in [0, 1), got {alpha}')
    return np.asarray(r0) * float(pass_index + 1) ** (-alpha)


@dataclass(frozen=True)
class NeighbourMask:
    """Prefix-only neighbour mask: ``key[i] == key[j]`` (if ``key``) and ``normals[i]·normals[j] >=
    min_cos`` (if ``normals``), evaluated by the compiled gather (and ``path_reuse_kernels.mask_rows``)."""

    key: np.ndarray | None = None
    normals: np.ndarray | None = None
    min_cos: float = -np.inf


def gather_neighbours(x: np.ndarray, valid: np.ndarray, radius: np.ndarray, *, cap: int,
                      rng: np.random.Generator, candidates: int | None = None,
                      accept: NeighbourMask | None = None) -> np.ndarray:
    """Capped neighbourhoods ``S_i``: the query itself in column 0, then up to ``cap − 1`` others.

    The others are a uniformly random subset (per query) of the valid records with
    ``‖x_j − x_i‖ < r_i`` that pass ``accept`` (or, with ``candidates``, of those among the
    ``candidates`` nearest, the query counted). Every choice
    depends only on prefix data (positions, radii, the ``accept`` mask) and on randomness
    independent of the suffixes, which is what SMIS needs (see ``estimators.path_reuse``).
    Compiled (``transport.path_reuse_kernels.gather_ball``: a hashed grid, both cores).

    Parameters
    ----------
    x : (n, 3)
        Query/record positions (the same set).
    valid : (n,) bool
        Rows that exist; invalid rows get an all ``−1`` row.
    radius : (n,) or float
        Per-query radius ``r_i`` (strict inequality; ``0`` gives ``S_i = {i}``).
    cap : int
        Maximum ``|S_i|`` (``>= 1``).
    rng : numpy Generator
        For the random subset: one uniform key per record; each query keeps the ``cap − 1`` masked
        candidates with the smallest keys. For one query that is a uniformly random subset; shared
        keys make nearby queries pick largely the same records, so their neighbourhoods overlap
        (as the paper's full balls do), which is what lets pass 2 share technique terms and
        shadow rays between queries.
    candidates : int, optional
        Restrict the subset to this many nearest records (default: none, the whole ball).
    accept : NeighbourMask, optional
        An extra prefix-only mask (e.g. PSF's normal and material tests, or equal prefix depth).

    Returns
    -------
    idx : (n, cap) int64, ``−1`` for empty slots; ``idx[i, 0] == i`` for valid ``i``; the others (a random
    subset) in no particular order.
    """
    from .path_reuse_kernels import gather_ball
    if cap < 1:
        raise ValueError(f'"max_neighbours" must be >= 1, got {cap}')
    x = np.ascontiguousarray(x, np.float64)
    valid = np.asarray(valid, bool)
    n = len(x)
    radius = np.ascontiguousarray(np.broadcast_to(np.asarray(radius, np.float64), (n,)))
    if np.any(~np.isfinite(radius[valid])) or np.any(radius[valid] < 0):
        raise ValueError("gather radius must be finite and >= 0")
    rows = np.flatnonzero(valid)
    if cap == 1 or len(rows) < 2 or float(radius[rows].max()) <= 0:
        idx = np.full((n, cap), -1, np.int64)
        idx[rows, 0] = rows
        return idx
    kc = None if candidates is None else int(min(max(candidates, 1), len(rows)))
    keys = rng.random(n)
    m = accept if accept is not None else NeighbourMask()
    return gather_ball(x, rows, radius, cap=cap, kc=kc, keys=keys, key=m.key, normals=m.normals,
                       min_cos=m.min_cos)


def build_clusters(x: np.ndarray, valid: np.ndarray, radius: np.ndarray, *, cap: int,
                   rng: np.random.Generator, key: np.ndarray | None = None) -> np.ndarray:
    """Shared neighbourhoods: disjoint groups of at most ``cap`` records (a jittered hashed grid).

    Each valid record gets a grid level from its radius (cell edge ``h = 2^round(log2(2 r_i))``, so
    records at similar distances share a level) and a cell ``floor((x + jitter_h) / h)``; the
    jitter is random per pass and level. Records with the same (level, cell, ``key``) form a
    cluster, which is cut at random into groups of at most ``cap``. Every query then uses its own
    group as ``S_i``: the same set for all its members, so SMIS denominators are shared (``O(cap)``
    work per record instead of ``O(cap²)``). The rule depends only on prefix data and independent
    randomness.

    Parameters
    ----------
    x, valid, radius : see :func:`gather_neighbours` (radius 0 gives singleton groups).
    cap : int
        Maximum group size (``>= 1``).
    rng : numpy Generator
    key : (n,) int, optional
        Extra integer that must agree within a group (e.g. the prefix depth).

    Returns
    -------
    M : (G, cap) int64, the members of each group (``−1`` padding); every valid record is in
    exactly one group.
    """
    if cap < 1:
        raise ValueError(f'"max_neighbours" must be >= 1, got {cap}')
    x = np.asarray(x, np.float64)
    valid = np.asarray(valid, bool)
    n = len(x)
    radius = np.broadcast_to(np.asarray(radius, np.float64), (n,))
    if np.any(~np.isfinite(radius[valid])) or np.any(radius[valid] < 0):
        raise ValueError("gather radius must be finite and >= 0")
    rows = np.flatnonzero(valid)
    if len(rows) == 0:
        return np.zeros((0, cap), np.int64)
    r = radius[rows]
    alone = r <= 0
    level = np.where(alone, 0, np.round(np.log2(np.where(alone, 1.0, 2.0 * r)))).astype(np.int64)
    # One jitter per grid level present (in ascending order of level), drawn before the permutation.
    lo = int(level.min())
    present = np.zeros(int(level.max()) - lo + 1, bool)
    present[level - lo] = True
    jitter = rng.random((int(present.sum()), 3))
    jitter_row = (np.cumsum(present) - 1)[level - lo]
    extra = np.zeros(len(rows), np.int64) if key is None else np.ascontiguousarray(np.asarray(key, np.int64)[rows])
    from .path_reuse_kernels import cluster_cells, cluster_order, fill_groups
    # Clusters = runs of equal (alone, key, level, cell) in a random order within each run: one
    # int64 per record when the fields fit in its bits (the usual case; runs found by hashing),
    # else a lexsort.
    cell, packed, fits = cluster_cells(x, rows, level, jitter, jitter_row, alone, extra, _CLUSTER_BITS)
    if fits:
        return fill_groups(packed, cluster_order(packed, rng.permutation(len(rows))), rows, cap)
    order = np.lexsort((rng.random(len(rows)), cell[:, 2], cell[:, 1], cell[:, 0], level, extra, alone))
    fields = (alone.astype(np.int64), extra, level, cell[:, 0], cell[:, 1], cell[:, 2])
    k_sorted = np.stack([f[order] for f in fields], 1)
    new = np.ones(len(rows), bool)
    new[1:] = np.any(k_sorted[1:] != k_sorted[:-1], axis=1)
    start = np.maximum.accumulate(np.where(new, np.arange(len(rows)), 0))
    rank = np.arange(len(rows)) - start
    gnew = new | (rank % cap == 0)
    gid = np.cumsum(gnew) - 1
    M = np.full((int(gid[-1]) + 1, cap), -1, np.int64)
    M[gid, rank % cap] = rows[order]
    return M


# Bits of the packed cluster key: (alone, key, level, cell x, y, z), each offset by its minimum.
_CLUSTER_BITS = np.array([1, 9, 8, 15, 15, 15], np.int64)


def rows_from_groups(M: np.ndarray, n: int) -> np.ndarray:
    """Per-record neighbour table ``(n, cap)`` from groups: the record itself first, then the rest
    of its group (``−1`` for records in no group)."""
    G, cap = M.shape
    idx = np.full((n, cap), -1, np.int64)
    if G == 0:
        return idx
    g, c = np.nonzero(M >= 0)
    rows = M[g, c]
    tab = M[g].copy()                              # (m, cap): the member's group
    tab[np.arange(len(g)), c] = tab[:, 0]          # swap the member into column 0
    tab[:, 0] = rows
    idx[rows] = tab
    return idx


# ---------------------------------------------------------------------------------------------
# Pass 1: one camera path per pixel, split at its first non-specular vertex
# ---------------------------------------------------------------------------------------------

class SceneBSDF:
    """World-space BSDF adapter over ``scene.bsdfs`` for the reuse estimators.

    ``eval_pdf(ids, n_s, w_in, w_out) -> (f·|cos θ_out|, pdf)`` with ``w_in`` towards the viewer;
    ``pdf(...)`` the BSDF-sampling pdf only. Delta components evaluate to 0.
    """

    def __init__(self, scene):
        from .integrator import eval_bsdf_world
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
        from .path_reuse_kernels import bsdf_table
        #: BSDF tables of the compiled SMIS kernels (None: a material they do not cover; numpy path).
        self.kernel_table = bsdf_table(scene.bsdfs)
        self.kernel_albedo = self._albedo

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
        from .sampling import build_frame, to_local
        from .integrator import _group_by_bsdf
        s, t = build_frame(n_s)
        wl = to_local(w_in, s, t, n_s)
        out = np.zeros((len(ids), 3))
        for b, lanes in _group_by_bsdf(np.asarray(ids)):
            out[lanes] = self.scene.bsdfs[b].albedo(wl[lanes])
        return out


def _pdf_kind(b) -> int:
    """1: one-sided diffuse (pdf = cos θo/π where cos θi, cos θo > 0); 2: two-sided diffuse
    (|cos θo|/π where cos θi cos θo > 0); 0: anything else (evaluated in the local frame)."""
    from .bsdfs import Diffuse, TwoSided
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

    Per-lane work is compiled (``transport.path_reuse_pass1_kernels``; their docstring gives the
    random-number layout); Python only calls Embree between the kernels, and ``trace_paths`` for the
    suffix beyond ``z`` (one call per depth of ``z``: its kernels take one depth per call).
    tests/reuse_reference.py is the numpy version with the same numbers."""
    from . import path_reuse_pass1_kernels as K
    from .integrator import _FAR_MAX, PathStats, path_depth_bound, trace_paths
    from .kernels_pt import k_camera_rays, k_shadow_add
    from .sampling_kernels import lane_uniforms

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
            prim, hu, hv = _skip_emitters(ks.G, tracer, d[:m], prim, hu, hv, stats)
        count_emission = not (integ.hide_emitters and depth == 0)
        m, bad = K.k_prefix(ks.G, ks.E, ks.B, m, prim, hu, hv, seed, depth, rr_depth, count_emission,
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
    S = (np.zeros(n, bool), np.zeros((n, 3)), np.zeros(n), np.zeros(n))
    c_lane, co32, cd32, c_d = np.empty(n, np.int64), np.empty((n, 3), np.float32), np.empty((n, 3), np.float32), \
        np.empty((n, 3))
    c_beta, c_eta, c_prev_p = np.empty((n, 3)), np.empty(n), np.empty((n, 3))
    c_prev_pdf, c_prev_delta, c_depth = np.empty(n), np.empty(n, bool), np.empty(n, np.int64)
    n_sh, n_c, bad = K.k_at_z(ks.G, ks.E, ks.B, _delta_of(scene), n_z, prim, hu, hv, seed, max_depth, rr_depth,
                              zlane, beta_z, eta_z,
                              (rec.x, rec.depth, rec.wi, rec.t, rec.z_hit, rec.z, rec.z_ns, rec.z_ng, rec.z_bsdf,
                               rec.z_delta, rec.nee_wo, rec.nee_w, rec.cont_wo), S,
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


def _skip_emitters(G, tracer, d, prim, hu, hv, stats, max_layers: int = 64):
    """``hide_emitters`` as Mitsuba 3's ``path``: a camera ray (direction ``d``, float64) that hits
    an area emitter passes through it, and through any emitter behind it, continuing from the hit
    in the same direction with no far limit (``si.spawn_ray(ray.d)``), so the pixel shows what lies
    behind the lamp. Returns the new ``(prim, u, v)`` of every ray (the environment is hidden by
    not counting emission at depth 0)."""
    from .rays import spawn_offset
    v0, e1, e2, fn, prim_em = G[0], G[1], G[2], G[3], G[8]
    copied = False
    for _ in range(max_layers):
        k = np.flatnonzero(prim >= 0)
        k = k[prim_em[prim[k]] >= 0]
        if not len(k):
            break
        if not copied:
            prim, hu, hv, copied = prim.copy(), hu.copy(), hv.copy(), True
        pr = prim[k]
        p = v0[pr] + e1[pr] * hu[k].astype(np.float64)[:, None] + e2[pr] * hv[k].astype(np.float64)[:, None]
        o = spawn_offset(p, fn[pr], d[k])
        prim[k], hu[k], hv[k] = tracer.intersect_raw(o.astype(np.float32), d[k].astype(np.float32))
        stats.rays += len(k)
    return prim, hu, hv


def _suffix_seed(seed_suffix, depth: int) -> np.uint64:
    """The stream of the suffix paths continued from ``z`` at ``depth`` (one ``trace_paths`` call):
    hashed, so that the calls of one block (one per depth of ``z``) draw unrelated numbers although
    their lanes are renumbered from 0 (stream positions are linear in lane and depth)."""
    return np.random.SeedSequence([int(seed_suffix), int(depth)]).generate_state(1, np.uint64)[0]


def _delta_of(scene) -> np.ndarray:
    return np.array([b.has_delta for b in scene.bsdfs], np.bool_)


def trace_reuse_pass(scene, seed_seq: np.random.SeedSequence, *, block: int = 16384):
    """Pass 1: one path per pixel; returns ``(ReuseVertices (W·H rows, row-major), PathStats)``.

    Pixel blocks get independent child streams (``seed_seq.spawn``) and run on
    :func:`transport.parallel.run_blocks` (threads or forked workers), so the records do not depend
    on the schedule. In one process (serial or threads) each block writes its rows of the pass's
    records in place; forked workers return theirs and the parent copies them in.
    """
    from .integrator import PathStats, warm_up
    from .parallel import default_mode, default_workers, run_blocks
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
    rec.check()
    return rec, stats


# ---------------------------------------------------------------------------------------------
# The two-stage renderer shared by SMIS path reuse and path space filtering
# ---------------------------------------------------------------------------------------------

from .progressive import ProgressiveRenderer  # noqa: E402


class PathReuseRenderer(ProgressiveRenderer):
    """Base of the path-reuse methods: pass 1 (records), gather, then :meth:`combine`.

    Each progressive pass traces one path per pixel (:func:`trace_reuse_pass`), gathers for every
    query vertex ``x_i`` a capped random neighbourhood within ``r_i = r_px · footprint(x_i) ·
    k^(−α)`` (:func:`gather_neighbours`; ``k`` the 1-based pass number) and lets the subclass
    turn the records into the radiance leaving each ``x_i`` towards its camera (emission
    excluded); the pixel is ``L_pre + α_i · that``.

    Parameters
    ----------
    radius_px : float, default 6
        Gather radius in pixels of screen space at ``x_i``'s camera-path distance (paper: 6).
    radius_alpha : float, default 0.25
        Shrink exponent α in ``r_k = r_0 k^(−α)``, ``0 <= α < 1``.
    max_neighbours : int, default 16
        Cap on ``|S_i|`` (the query included).
    candidates : int, optional
        Take the random subset from only this many nearest records (default: from every record
        within ``r_i``).
    neighbourhood : {"ball", "groups"}, default "ball"
        ``"ball"``: each query's own random subset of the records within ``r_i`` (the paper's
        sliding neighbourhood; :func:`gather_neighbours`). ``"groups"``: disjoint groups of a
        jittered hashed grid with cells of about ``2 r_i`` (:func:`build_clusters`), shared by their
        members, so that SMIS needs ``O(cap)`` instead of ``O(cap²)`` pdfs/shadow rays per pixel.

    calibration : str, optional
        Where the parameter values came from (e.g. the calibration seeds of
        ``benchmarks/tune_path_reuse.py``, set by the manifest's ``tuned`` file). Recorded with the
        results and shown in the reports; it does not change the image.

    Notes
    -----
    Media are not supported (a scene with the ``medium`` feature raises ``SceneError``).
    """

    sample_unit = "spp"
    uses_gather = True

    def __init__(self, *, radius_px: float = 6.0, radius_alpha: float = 0.25, max_neighbours: int = 16,
                 candidates: int | None = None, neighbourhood: str = "ball", samples_per_pass: int = 1,
                 calibration: str | None = None, **options):
        if samples_per_pass != 1:
            raise ValueError(f'"samples_per_pass" must be 1 for path reuse (one path per pixel per pass), '
                             f'got {samples_per_pass}')
        super().__init__(samples_per_pass=1, **options)
        if not (np.isfinite(radius_px) and radius_px >= 0):
            raise ValueError(f'"radius_px" must be >= 0, got {radius_px}')
        if not 0.0 <= radius_alpha < 1.0:
            raise ValueError(f'"radius_alpha" must be in [0, 1), got {radius_alpha}')
        if int(max_neighbours) != max_neighbours or max_neighbours < 1:
            raise ValueError(f'"max_neighbours" must be >= 1, got {max_neighbours}')
        self.radius_px = float(radius_px)
        self.radius_alpha = float(radius_alpha)
        self.max_neighbours = int(max_neighbours)
        self.candidates = candidates
        if neighbourhood not in ("ball", "groups"):
            raise ValueError(f'unknown "neighbourhood" {neighbourhood!r}; valid: \'ball\', \'groups\'')
        self.neighbourhood = neighbourhood
        self.calibration = None if calibration is None else str(calibration)

    #: With ``neighbourhood="groups"``: does :meth:`combine` need the per-record table ``idx``
    #: (else, when :meth:`accept` masks nothing, it gets ``idx=None`` and works on ``groups``).
    rows_with_groups: bool = True

    # ----- Subclass duties -----
    def accept(self, rec: ReuseVertices) -> NeighbourMask | None:
        """Prefix-only neighbour mask (None: all within the radius)."""
        return None

    def group_key(self, rec: ReuseVertices):
        """Integer per record that must agree within a group (``neighbourhood="groups"``)."""
        return None

    def combine(self, scene, state, rec: ReuseVertices, idx: np.ndarray, counters, timer,
                groups: np.ndarray | None = None) -> np.ndarray:
        """Radiance leaving each ``x_i`` towards its camera, emission excluded, ``(n, 3)``.

        ``idx`` is the per-record neighbour table (self first); ``groups`` the group table when
        ``neighbourhood == "groups"`` (then ``idx`` rows are the groups, masked by :meth:`accept`, or
        None where :attr:`rows_with_groups` is False and nothing is masked).
        """
        raise NotImplementedError(f"{type(self).__name__} must implement combine()")

    # ----- Pipeline -----
    def prepare(self, scene, seed, timer):
        from .errors import SceneError
        if "medium" in scene.features:
            raise SceneError(f"{scene.path}: path reuse ({self.name}) does not support participating media")
        scene.tracer
        scene.emitter_set
        return {"bsdf": SceneBSDF(scene)}

    def radius(self, scene, rec: ReuseVertices, pass_index: int) -> np.ndarray:
        r0 = footprint_radius(rec.path_len, width=scene.camera.width, x_fov_deg=scene.camera.x_fov,
                              pixels=self.radius_px)
        return progressive_radius(r0, pass_index, self.radius_alpha)

    def image_from_records(self, scene, state, rec: ReuseVertices, pass_index: int,
                           rng: np.random.Generator, counters, timer) -> np.ndarray:
        """Pass 2 on given records: gather, combine, and the pass image ``(H, W, 3)``."""
        groups = None
        with timer("gather"):
            r = self.radius(scene, rec, pass_index)
            if self.neighbourhood == "groups":
                groups = build_clusters(rec.x, rec.valid, r, cap=self.max_neighbours, rng=rng,
                                        key=self.group_key(rec))
                acc = self.accept(rec)
                if acc is None and not self.rows_with_groups:
                    idx = None                  # combine works on the groups alone
                    size = (groups >= 0).sum(axis=1)
                    counters["neighbours"] += int((size * size).sum())
                else:
                    idx = rows_from_groups(groups, len(rec))
                    if acc is not None:
                        from .path_reuse_kernels import mask_rows
                        mask_rows(idx, key=acc.key, normals=acc.normals, min_cos=acc.min_cos)
            else:
                idx = gather_neighbours(rec.x, rec.valid, r, cap=self.max_neighbours, rng=rng,
                                        candidates=self.candidates, accept=self.accept(rec))
        if idx is not None:
            counters["neighbours"] += int((idx >= 0).sum())
        L_out = self.combine(scene, state, rec, idx, counters, timer, groups=groups)
        img = rec.L_pre + rec.alpha * np.where(rec.valid[:, None], L_out, 0.0)
        return img.reshape(scene.camera.height, scene.camera.width, 3)

    def render_pass(self, scene, state, pass_index, samples, rng_seed, timer, counters):
        s_trace, s_gather = rng_seed.spawn(2)
        with timer("pass1"):
            rec, stats = trace_reuse_pass(scene, s_trace)
        counters["rays"] += stats.rays
        counters["invalid_samples"] += stats.invalid
        return self.image_from_records(scene, state, rec, pass_index, np.random.default_rng(s_gather),
                                       counters, timer)
