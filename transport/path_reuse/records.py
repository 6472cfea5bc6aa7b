"""Shared machinery of the path-reuse application (paper §4, ``../shared/paper/NOTES.md`` §4).

Pass 1 traces one camera path per pixel and stores, at its first non-specular vertex ``x``, a
:class:`ReuseVertices` record (struct of arrays, one row per pixel). Pass 2 gathers, for every
query vertex ``x_i``, a capped set of neighbouring records ``S_i`` (:func:`gather_neighbours`) and
combines their suffixes: SMIS (``estimators.path_reuse``) or Keller et al.'s path space filtering
(``baselines.path_space_filtering``). Both import this module; it imports neither.

The path split (eq. 13): a camera path ``x̄ = ȳ z̄`` with prefix ``ȳ`` ending at ``x`` and
suffix ``z̄`` starting at the first vertex ``z`` hit by the continuation ray from ``x``. The
record keeps everything needed to re-evaluate a suffix for a *different* prefix:

* ``L_pre``   — pixel contribution of emission seen before and at ``x`` (camera throughput included),
  and at ``z`` where ``x``'s sample took a delta lobe (which next-event estimation cannot sample);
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
           "rows_from_groups", "z_transmits",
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
        Pixel contribution of emission seen before and at ``x`` (α included), and at ``z`` after a
        delta lobe at ``x``.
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


def z_transmits(rec: ReuseVertices, bsdf) -> np.ndarray:
    """Per record: ``z`` was hit and its BSDF transmits (the adapter's ``transmits`` per BSDF id,
    e.g. ``SceneBSDF.transmits``; an adapter without it has reflection-only BSDFs), (n,) bool."""
    transmits = getattr(bsdf, "transmits", None)
    if transmits is None:
        return np.zeros(len(rec), bool)
    return np.asarray(transmits, bool)[rec.z_bsdf] & rec.z_hit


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
    min_cos`` (if ``normals``), evaluated by the compiled gather (and ``gather_kernels.mask_rows``)."""

    key: np.ndarray | None = None
    normals: np.ndarray | None = None
    min_cos: float = -np.inf


def check_gather_args(x, valid, radius, cap: int):
    """The argument checks :func:`gather_neighbours` and :func:`build_clusters` share: ``cap >= 1``
    and finite radii ``>= 0`` on valid rows. Returns ``(x, valid, radius, rows)``: float64 positions,
    the bool mask, the radii broadcast to ``(n,)`` (read-only) and the valid rows."""
    if cap < 1:
        raise ValueError(f'"max_neighbours" must be >= 1, got {cap}')
    x = np.asarray(x, np.float64)
    valid = np.asarray(valid, bool)
    radius = np.broadcast_to(np.asarray(radius, np.float64), (len(x),))
    if np.any(~np.isfinite(radius[valid])) or np.any(radius[valid] < 0):
        raise ValueError("gather radius must be finite and >= 0")
    return x, valid, radius, np.flatnonzero(valid)


def cluster_levels(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid levels of :func:`build_clusters` for radii ``r``: ``(alone, level)``, ``alone`` where
    ``r <= 0`` (singleton groups, level 0), else ``level = round(log2(2 r))`` (cell edge ``2^level``)."""
    alone = r <= 0
    level = np.where(alone, 0, np.round(np.log2(np.where(alone, 1.0, 2.0 * r)))).astype(np.int64)
    return alone, level


def gather_neighbours(x: np.ndarray, valid: np.ndarray, radius: np.ndarray, *, cap: int,
                      rng: np.random.Generator, candidates: int | None = None,
                      accept: NeighbourMask | None = None) -> np.ndarray:
    """Capped neighbourhoods ``S_i``: the query itself in column 0, then up to ``cap − 1`` others.

    The others are a uniformly random subset (per query) of the valid records with
    ``‖x_j − x_i‖ < r_i`` that pass ``accept`` (or, with ``candidates``, of those among the
    ``candidates`` nearest, the query counted). Every choice
    depends only on prefix data (positions, radii, the ``accept`` mask) and on randomness
    independent of the suffixes, which is what SMIS needs (see ``estimators.path_reuse``).
    Compiled (``transport.path_reuse.gather_kernels.gather_ball``: a hashed grid, both cores).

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
    from .gather_kernels import gather_ball
    x, valid, radius, rows = check_gather_args(x, valid, radius, cap)
    x, radius = np.ascontiguousarray(x), np.ascontiguousarray(radius)
    n = len(x)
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
    x, valid, radius, rows = check_gather_args(x, valid, radius, cap)
    if len(rows) == 0:
        return np.zeros((0, cap), np.int64)
    alone, level = cluster_levels(radius[rows])
    # One jitter per grid level present (in ascending order of level), drawn before the permutation.
    lo = int(level.min())
    present = np.zeros(int(level.max()) - lo + 1, bool)
    present[level - lo] = True
    jitter = rng.random((int(present.sum()), 3))
    jitter_row = (np.cumsum(present) - 1)[level - lo]
    extra = np.zeros(len(rows), np.int64) if key is None else np.ascontiguousarray(np.asarray(key, np.int64)[rows])
    from .cluster_kernels import cluster_cells, cluster_order, fill_groups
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


