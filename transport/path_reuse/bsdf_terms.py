"""Pass 2's BSDF values and technique pdfs, per lane (numba), and the record arrays in kernel layout.

Cosine-only BSDFs (``SceneBSDF.pdf_kinds``) in closed form; every other BSDF through the path
tracer's compiled BSDFs (``transport.bsdf_kernels.bsdf_eval_pdf`` on the scene's packed table
``B = (types, params, tables)``, or ``bsdf_eval`` where only the value is needed), so pass 2
covers every BSDF the path tracer does. Delta lobes
evaluate to 0 there; the estimators keep their suffixes for the own pixel only.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..bsdf_kernels import bsdf_eval, bsdf_eval_pdf
from ..sampling_kernels import build_frame1
from ..parallel import run_threads
from .records import z_transmits
from .threads import parts as _parts, spans as _spans

__all__ = ["PassTwoRecords"]


@kernel(inline="always")
def eval_local(B, b, wix, wiy, wiz, wox, woy, woz):
    """``(f·|cos θo| rgb, pdf)`` of BSDF row ``b`` for one local direction pair (``wi`` towards
    the viewer), by the path tracer's :func:`~transport.bsdf_kernels.bsdf_eval_pdf`."""
    types, P, T = B
    return bsdf_eval_pdf(types, P, T, b, wix, wiy, wiz, wox, woy, woz)


@kernel(inline="always")
def _f_world(B, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``eval_bsdf_world``'s f for one lane (frame ``fr`` = (s, t) of the normal ``n``), without
    the pdf (:func:`~transport.bsdf_kernels.bsdf_eval`)."""
    sx, sy, sz, tx, ty, tz = fr
    types, P, T = B
    return bsdf_eval(types, P, T, b,
                     ix * sx + iy * sy + iz * sz, ix * tx + iy * ty + iz * tz, ix * nx + iy * ny + iz * nz,
                     ox * sx + oy * sy + oz * sz, ox * tx + oy * ty + oz * tz, ox * nx + oy * ny + oz * nz)


@kernel(inline="always")
def _eval_x(B, kinds, albedo, b, ns, frame, i, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s f for record ``i``'s BSDF ``b`` (cosine-only kinds in closed form; the
    pdf only for those, 0 for the others)."""
    nx, ny, nz = ns[i, 0], ns[i, 1], ns[i, 2]
    kd = kinds[b]
    if kd != 0:
        ci = nx * ix + ny * iy + nz * iz
        co = nx * ox + ny * oy + nz * oz
        ok = (ci > 0 and co > 0) if kd == 1 else ci * co > 0
        if not ok:
            return 0.0, 0.0, 0.0, 0.0
        p = abs(co) / math.pi
        return albedo[b, 0] * p, albedo[b, 1] * p, albedo[b, 2] * p, p
    fr = (frame[i, 0, 0], frame[i, 0, 1], frame[i, 0, 2], frame[i, 1, 0], frame[i, 1, 1], frame[i, 1, 2])
    f0, f1, f2 = _f_world(B, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz)
    return f0, f1, f2, 0.0


@kernel(inline="always")
def _suffix_R(B, kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L, j, wx, wy, wz):
    """``suffix_radiance`` of suffix ``j`` for the incoming direction ``w`` with
    ``SceneBSDF.eval_pdf`` (caller checks ``z_hit & ~z_delta``); ``z_fr``, ``nee_lo``, ``cont_lo``:
    :class:`PassTwoRecords`' frame of ``z`` and its two outgoing directions in it."""
    b = z_bsdf[j]
    lz = wx * z_fr[j, 2, 0] + wy * z_fr[j, 2, 1] + wz * z_fr[j, 2, 2]
    if kinds[b] != 0:
        a0, a1, a2 = _f_closed_cos(kinds, albedo, b, lz, nee_lo[j, 2])
        c0, c1, c2 = _f_closed_cos(kinds, albedo, b, lz, cont_lo[j, 2])
    else:
        # A term of weight 0 (NEE blocked, or the path ended at z) is not evaluated.
        types, P, T = B
        lx = wx * z_fr[j, 0, 0] + wy * z_fr[j, 0, 1] + wz * z_fr[j, 0, 2]
        ly = wx * z_fr[j, 1, 0] + wy * z_fr[j, 1, 1] + wz * z_fr[j, 1, 2]
        a0 = a1 = a2 = c0 = c1 = c2 = 0.0
        if nee_w[j, 0] != 0 or nee_w[j, 1] != 0 or nee_w[j, 2] != 0:
            a0, a1, a2 = bsdf_eval(types, P, T, b, lx, ly, lz, nee_lo[j, 0], nee_lo[j, 1], nee_lo[j, 2])
        if cont_L[j, 0] != 0 or cont_L[j, 1] != 0 or cont_L[j, 2] != 0:
            c0, c1, c2 = bsdf_eval(types, P, T, b, lx, ly, lz, cont_lo[j, 0], cont_lo[j, 1], cont_lo[j, 2])
    return (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
            a2 * nee_w[j, 2] + c2 * cont_L[j, 2])


@kernel(inline="always")
def _suffix_R_closed(kinds, albedo, z_bsdf, z_fr, nee_lo, nee_w, cont_lo, cont_L, j, wx, wy, wz):
    """:func:`_suffix_R` where suffix ``j``'s BSDF has a closed form: ``(R, ok)``, ``ok`` false where
    it has none (then use :func:`_suffix_R`)."""
    b = z_bsdf[j]
    if kinds[b] == 0:
        return 0.0, 0.0, 0.0, False
    lz = wx * z_fr[j, 2, 0] + wy * z_fr[j, 2, 1] + wz * z_fr[j, 2, 2]
    a0, a1, a2 = _f_closed_cos(kinds, albedo, b, lz, nee_lo[j, 2])
    c0, c1, c2 = _f_closed_cos(kinds, albedo, b, lz, cont_lo[j, 2])
    return (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
            a2 * nee_w[j, 2] + c2 * cont_L[j, 2], True)


@kernel(inline="always")
def _q_closed(kinds, bsdf, ns, cos_i, k, Dx, Dy, Dz, d2, bn):
    """``_technique_pdf_area`` for one technique ``k`` (``D = z − x_k``, ``bn = |m_z·D|``) where
    ``x_k``'s BSDF is cosine-only (closed form); ``−1`` for any other BSDF (:func:`_q_general`).
    Kept apart so that the hot loops stay small."""
    kd = kinds[bsdf[k]]
    if kd == 0:
        return -1.0
    a = Dx * ns[k, 0] + Dy * ns[k, 1] + Dz * ns[k, 2]
    ci = cos_i[k]
    if kd == 1:
        v = a if (ci > 0 and a > 0) else 0.0
    else:
        v = abs(a) if ci * a > 0 else 0.0
    dd = d2 if d2 > 0 else np.inf
    return v * bn * (1.0 / (math.pi * dd ** 2))


@kernel(inline="always")
def _q_general(B, bsdf, frame, wo_loc, k, Dx, Dy, Dz, d2, bn):
    """The same term for any BSDF: its pdf in ``x_k``'s local frame."""
    if not d2 > 0:
        return 0.0
    dist = math.sqrt(d2)
    ux, uy, uz = Dx / dist, Dy / dist, Dz / dist
    lx = frame[k, 0, 0] * ux + frame[k, 0, 1] * uy + frame[k, 0, 2] * uz
    ly = frame[k, 1, 0] * ux + frame[k, 1, 1] * uy + frame[k, 1, 2] * uz
    lz = frame[k, 2, 0] * ux + frame[k, 2, 1] * uy + frame[k, 2, 2] * uz
    _, _, _, p = eval_local(B, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2], lx, ly, lz)
    return p * bn / dist / d2


@kernel(inline="always")
def _f_closed_cos(kinds, albedo, b, ci, co):
    """The closed form ``f·|cos θo|`` of cosine-only BSDF ``b`` from the two cosines with the
    shading normal."""
    kd = kinds[b]
    ok = (ci > 0 and co > 0) if kd == 1 else ci * co > 0
    if not ok:
        return 0.0, 0.0, 0.0
    p = abs(co) / math.pi
    return albedo[b, 0] * p, albedo[b, 1] * p, albedo[b, 2] * p


@kernel(inline="always")
def _f_closed(kinds, albedo, b, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s closed form ``f·|cos θo|`` of a cosine-only BSDF; the last value is
    False for any other BSDF (then use :func:`_eval_x` / :func:`_suffix_R`)."""
    if kinds[b] == 0:
        return 0.0, 0.0, 0.0, False
    f0, f1, f2 = _f_closed_cos(kinds, albedo, b, nx * ix + ny * iy + nz * iz, nx * ox + ny * oy + nz * oz)
    return f0, f1, f2, True


@kernel(inline="always")
def _frame_into(ns, fr, k):
    """Row ``k`` of ``fr``: the shading frame of ``ns[k]`` (rows ``s, t, n``, Mitsuba's
    ``coordinate_system``)."""
    nx, ny, nz = ns[k, 0], ns[k, 1], ns[k, 2]
    sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
    fr[k, 0, 0], fr[k, 0, 1], fr[k, 0, 2] = sx, sy, sz
    fr[k, 1, 0], fr[k, 1, 1], fr[k, 1, 2] = tx, ty, tz
    fr[k, 2, 0], fr[k, 2, 1], fr[k, 2, 2] = nx, ny, nz


@kernel(inline="always")
def _local_into(fr, k, v, out):
    """Row ``k`` of ``out``: the direction ``v[k]`` in the frame ``fr[k]``."""
    for r in range(3):
        out[k, r] = fr[k, r, 0] * v[k, 0] + fr[k, r, 1] * v[k, 1] + fr[k, r, 2] * v[k, 2]


@kernel(_nrt=False)
def _frames_into(ns, wo, frame, wo_loc, cos_i, r0, r1):
    """Records ``r0 ≤ k < r1``: the local shading frame, ``ω_o`` in it and ``cos θ_o``."""
    for k in range(r0, r1):
        _frame_into(ns, frame, k)
        _local_into(frame, k, wo, wo_loc)
        cos_i[k] = wo_loc[k, 2]


@kernel(_nrt=False)
def _z_frames_into(z_ns, nee_wo, cont_wo, z_fr, nee_lo, cont_lo, r0, r1):
    """Records ``r0 ≤ j < r1``: ``z_j``'s shading frame and its NEE and continuation directions in
    it, once per record rather than once per pair."""
    for j in range(r0, r1):
        _frame_into(z_ns, z_fr, j)
        _local_into(z_fr, j, nee_wo, nee_lo)
        _local_into(z_fr, j, cont_wo, cont_lo)


@kernel(_nrt=False)
def _z_closed_R_into(kinds, albedo, z_bsdf, nee_lo, nee_w, cont_lo, cont_L, z_Rc, r0, r1):
    """Records ``r0 ≤ j < r1`` whose ``z_j`` BSDF is cosine-only: :func:`_suffix_R_closed` of an
    incoming direction above (``z_Rc[j, 0]``) and below (``z_Rc[j, 1]``) the shading surface. A
    cosine-only BSDF's value depends on that side alone, so a pair needs only the sign of its
    ``cos θ`` at ``z_j`` (0 where ``cos θ = 0``)."""
    for j in range(r0, r1):
        b = z_bsdf[j]
        if kinds[b] == 0:
            continue
        for side in range(2):
            ci = 1.0 if side == 0 else -1.0
            a0, a1, a2 = _f_closed_cos(kinds, albedo, b, ci, nee_lo[j, 2])
            c0, c1, c2 = _f_closed_cos(kinds, albedo, b, ci, cont_lo[j, 2])
            z_Rc[j, side, 0] = a0 * nee_w[j, 0] + c0 * cont_L[j, 0]
            z_Rc[j, side, 1] = a1 * nee_w[j, 1] + c1 * cont_L[j, 1]
            z_Rc[j, side, 2] = a2 * nee_w[j, 2] + c2 * cont_L[j, 2]


class PassTwoRecords:
    """Record arrays, shading frames and the packed BSDF table ``B`` in the layout the kernels take."""

    def __init__(self, rec, bsdf):
        c = np.ascontiguousarray
        table = bsdf.kernel_table                      # a transport.bsdf_kernels.BSDFTable
        self.B = (c(table.types), c(table.params), c(table.tables))
        nb = len(table.types)
        self.kinds = c(np.zeros(nb, np.int8) if bsdf.pdf_kinds is None else bsdf.pdf_kinds)
        self.albedo = c(np.zeros((nb, 3)) if bsdf.kernel_albedo is None else bsdf.kernel_albedo)
        for name in ("x", "n_s", "n_g", "wo", "wi", "t", "f_wi", "z", "z_ng", "nee_w", "cont_L", "L_hat",
                     "pdf_wi"):
            setattr(self, name, c(getattr(rec, name), np.float64))
        self.bsdf = c(rec.bsdf, np.int64)
        self.z_bsdf = c(rec.z_bsdf, np.int64)
        self.z_tr = c(z_transmits(rec, bsdf))         # no side rule at a z whose BSDF transmits
        n = len(self.n_s)
        self.frame, self.wo_loc, self.cos_i = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n)
        self.z_fr, self.nee_lo, self.cont_lo = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty((n, 3))
        z_ns, nee_wo, cont_wo = (c(getattr(rec, name), np.float64) for name in ("z_ns", "nee_wo", "cont_wo"))
        spans = _spans(n, _parts(n, 16384))
        run_threads(_frames_into, [(self.n_s, self.wo, self.frame, self.wo_loc, self.cos_i, a, b) for a, b in spans])
        run_threads(_z_frames_into, [(z_ns, nee_wo, cont_wo, self.z_fr, self.nee_lo, self.cont_lo, a, b)
                                     for a, b in spans])
        self.z_Rc = np.zeros((n, 2, 3))
        run_threads(_z_closed_R_into, [(self.kinds, self.albedo, self.z_bsdf, self.nee_lo, self.nee_w, self.cont_lo,
                                        self.cont_L, self.z_Rc, a, b) for a, b in spans])
