"""Pass 2's BSDF values and technique pdfs, per lane (numba), and the record arrays in kernel layout.

Closed forms for cosine-only BSDFs (``SceneBSDF.pdf_kinds``), the scene's BSDF table for the rest.
"""
from __future__ import annotations

import math

import numpy as np

from ..jit import kernel
from ..bsdf_kernels import fresnel_conductor1
from ..sampling_kernels import build_frame1
from .threads import parts as _parts, run_threads, spans as _spans

__all__ = ["bsdf_table", "PassTwoRecords"]


# =============================================================================================
# BSDFs: table and scalar evaluation (Mitsuba's diffuse, roughconductor, twosided)
# =============================================================================================

T_NONE, T_DIFFUSE, T_ROUGHCONDUCTOR, T_TWOSIDED = 0, 1, 2, 3


def bsdf_table(bsdfs):
    """``(itab (m, 4) int64, ftab (m, 14) float64)`` for the kernels, or None if a smooth BSDF is
    of a kind they do not know (then the numpy path is used).

    Row ``b`` is ``scene.bsdfs[b]``; a ``twosided`` row points at two extra rows (front, back).
    ``itab`` = (type, ggx, sample_visible, fresnel_none | front, back); ``ftab`` = (reflectance
    rgb, α_u, α_v, η rgb, k rgb, specular_reflectance rgb).
    """
    from ..bsdfs import Diffuse, RoughConductor, TwoSided
    rows_i, rows_f = [], []

    def row(b):
        it, ft = np.zeros(4, np.int64), np.zeros(14)
        if type(b) is Diffuse:
            it[0] = T_DIFFUSE
            ft[0:3] = b._colour("reflectance")
        elif type(b) is RoughConductor:
            it[0] = T_ROUGHCONDUCTOR
            it[1] = b.distr.kind == "ggx"
            it[2] = bool(b.distr.sample_visible)
            eta, k = b._colour("eta"), b._colour("k")
            it[3] = bool(np.all(eta == 0.0) and np.all(k == 1.0))
            ft[3:5] = b.distr.alpha_u, b.distr.alpha_v
            ft[5:8], ft[8:11], ft[11:14] = eta, k, b._colour("specular_reflectance")
        elif not b.has_smooth:
            it[0] = T_NONE
        else:
            return None
        return it, ft

    extra = []
    for b in bsdfs:
        if type(b) is TwoSided:
            rows_i.append(np.array([T_TWOSIDED, 0, 0, 0], np.int64))
            rows_f.append(np.zeros(14))
            extra.append((len(rows_i) - 1, b.front, b.back))
            continue
        r = row(b)
        if r is None:
            return None
        rows_i.append(r[0])
        rows_f.append(r[1])
    for at, front, back in extra:
        for side, b in ((1, front), (2, back)):
            if type(b) is TwoSided:
                return None
            r = row(b)
            if r is None:
                return None
            rows_i[at][side] = len(rows_i)
            rows_i.append(r[0])
            rows_f.append(r[1])
    if not rows_i:
        return np.zeros((1, 4), np.int64), np.zeros((1, 14))
    return np.ascontiguousarray(rows_i), np.ascontiguousarray(rows_f)


@kernel
def _D(ggx, au, av, x, y, z):
    z2 = z * z
    if ggx:
        r = 1.0 / (math.pi * au * av * ((x / au) ** 2 + (y / av) ** 2 + z2) ** 2)
    else:
        r = math.exp(-((x / au) ** 2 + (y / av) ** 2) / z2) / (math.pi * au * av * z2 * z2)
    return r if r * z > 1e-20 else 0.0


@kernel
def _G1(ggx, au, av, vx, vy, vz, mx, my, mz):
    xy = (au * vx) ** 2 + (av * vy) ** 2
    if (vx * mx + vy * my + vz * mz) * vz <= 0.0:
        return 0.0
    if xy == 0.0:
        return 1.0
    tan2 = xy / (vz * vz)
    if ggx:
        return 2.0 / (1.0 + math.sqrt(1.0 + tan2))
    a = 1.0 / math.sqrt(tan2)
    if a >= 1.6:
        return 1.0
    a2 = a * a
    return (3.535 * a + 2.181 * a2) / (1.0 + 2.276 * a + 2.577 * a2)


@kernel(inline="always")
def _eval_local_one(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf):
    """``(f·cos θo rgb, pdf)`` of a one-sided row (diffuse / roughconductor / none), local frame
    (the roughconductor's f only ``want_f``, its pdf only ``want_pdf``, else 0)."""
    ty = itab[b, 0]
    if ty == 1:
        if wiz > 0.0 and woz > 0.0:
            p = woz / math.pi
            return ftab[b, 0] * p, ftab[b, 1] * p, ftab[b, 2] * p, p
        return 0.0, 0.0, 0.0, 0.0
    if ty != 2 or not (wiz > 0.0 and woz > 0.0):
        return 0.0, 0.0, 0.0, 0.0
    ggx, vis = itab[b, 1] != 0, itab[b, 2] != 0
    au, av = ftab[b, 3], ftab[b, 4]
    hx, hy, hz = wix + wox, wiy + woy, wiz + woz
    hn = math.sqrt(hx * hx + hy * hy + hz * hz)
    hx, hy, hz = hx / hn, hy / hn, hz / hn
    D = _D(ggx, au, av, hx, hy, hz)
    wih = wix * hx + wiy * hy + wiz * hz
    woh = wox * hx + woy * hy + woz * hz
    pdf = 0.0
    if want_pdf and wih > 0.0 and woh > 0.0:
        if vis:
            pdf = D * _G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) / (4.0 * wiz)
        else:
            pdf = D * hz / (4.0 * woh)
    if not want_f or D == 0.0:
        return 0.0, 0.0, 0.0, pdf
    G = _G1(ggx, au, av, wix, wiy, wiz, hx, hy, hz) * _G1(ggx, au, av, wox, woy, woz, hx, hy, hz)
    s = D * G / (4.0 * wiz)
    if itab[b, 3] != 0:
        return s * ftab[b, 11], s * ftab[b, 12], s * ftab[b, 13], pdf
    return (s * (ftab[b, 11] * fresnel_conductor1(wih, ftab[b, 5], ftab[b, 8])),
            s * (ftab[b, 12] * fresnel_conductor1(wih, ftab[b, 6], ftab[b, 9])),
            s * (ftab[b, 13] * fresnel_conductor1(wih, ftab[b, 7], ftab[b, 10])), pdf)


@kernel(inline="always")
def _eval_local(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf=True):
    """:func:`_eval_local_one` with ``twosided`` rows resolved (back side: z flipped)."""
    if itab[b, 0] == 3:
        if wiz > 0.0:
            return _eval_local_one(itab, ftab, itab[b, 1], wix, wiy, wiz, wox, woy, woz, want_f, want_pdf)
        if wiz < 0.0:
            return _eval_local_one(itab, ftab, itab[b, 2], wix, wiy, -wiz, wox, woy, -woz, want_f, want_pdf)
        return 0.0, 0.0, 0.0, 0.0
    return _eval_local_one(itab, ftab, b, wix, wiy, wiz, wox, woy, woz, want_f, want_pdf)


@kernel(inline="always")
def _eval_world(itab, ftab, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``eval_bsdf_world``'s f for one lane (frame ``fr`` = (s, t) of the normal ``n``); the pdf
    returned is not computed (0) for roughconductor rows: no caller needs it."""
    sx, sy, sz, tx, ty, tz = fr
    return _eval_local(itab, ftab, b,
                       ix * sx + iy * sy + iz * sz, ix * tx + iy * ty + iz * tz, ix * nx + iy * ny + iz * nz,
                       ox * sx + oy * sy + oz * sz, ox * tx + oy * ty + oz * tz, ox * nx + oy * ny + oz * nz,
                       True, False)


@kernel(inline="always")
def _eval_x(itab, ftab, kinds, albedo, b, ns, frame, i, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s f for record ``i``'s BSDF ``b`` (cosine-only kinds in closed form; the
    pdf only for those)."""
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
    return _eval_world(itab, ftab, b, fr, nx, ny, nz, ix, iy, iz, ox, oy, oz)


@kernel(inline="always")
def _suffix_R(itab, ftab, kinds, albedo, z_bsdf, z_ns, nee_wo, nee_w, cont_wo, cont_L, j, wx, wy, wz):
    """``suffix_radiance`` of suffix ``j`` for the incoming direction ``w`` with
    ``SceneBSDF.eval_pdf`` (caller checks ``z_hit & ~z_delta``)."""
    b = z_bsdf[j]
    nx, ny, nz = z_ns[j, 0], z_ns[j, 1], z_ns[j, 2]
    if kinds[b] != 0:
        a0, a1, a2, _ = _f_closed(kinds, albedo, b, nx, ny, nz, wx, wy, wz, nee_wo[j, 0], nee_wo[j, 1], nee_wo[j, 2])
        c0, c1, c2, _ = _f_closed(kinds, albedo, b, nx, ny, nz, wx, wy, wz, cont_wo[j, 0], cont_wo[j, 1],
                                  cont_wo[j, 2])
    else:
        fr = build_frame1(nx, ny, nz)
        a0, a1, a2, _ = _eval_world(itab, ftab, b, fr, nx, ny, nz, wx, wy, wz, nee_wo[j, 0], nee_wo[j, 1],
                                    nee_wo[j, 2])
        c0, c1, c2, _ = _eval_world(itab, ftab, b, fr, nx, ny, nz, wx, wy, wz, cont_wo[j, 0], cont_wo[j, 1],
                                    cont_wo[j, 2])
    return (a0 * nee_w[j, 0] + c0 * cont_L[j, 0], a1 * nee_w[j, 1] + c1 * cont_L[j, 1],
            a2 * nee_w[j, 2] + c2 * cont_L[j, 2])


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


@kernel(_nrt=False)
def _technique_consts(itab, ftab, kinds, bsdf, wo_loc, tb, tq):
    """Per technique ``k``, what its GGX visible-normal pdf needs besides the new direction
    (:func:`_q_general`): ``tb[k]`` the one-sided row (``twosided`` resolved by the side of
    ``ω_o^k``), −1 where the pdf is 0 for every direction, −2 for cosine-only BSDFs (closed form)
    and −3 for other rows (general path); ``tq[k]`` = ``(G1(ω_o)/(4 cos θ_o), 1/α_u², 1/α_v²,
    1/(π α_u α_v), side)``. ``G1(ω_o, h)`` is ``G1(ω_o)`` wherever the pdf is non-zero
    (``ω_o·h > 0``), so it is computed once per technique."""
    for k in range(len(bsdf)):
        b = bsdf[k]
        if kinds[b] != 0:
            tb[k] = -2
            continue
        side = 1.0
        if itab[b, 0] == T_TWOSIDED:
            if wo_loc[k, 2] > 0.0:
                b = itab[b, 1]
            elif wo_loc[k, 2] < 0.0:
                b = itab[b, 2]
                side = -1.0
            else:
                tb[k] = -1
                continue
        if itab[b, 0] != T_ROUGHCONDUCTOR or itab[b, 1] == 0 or itab[b, 2] == 0:
            tb[k] = -1 if itab[b, 0] == T_NONE else -3
            continue
        wx, wy, wz = wo_loc[k, 0], wo_loc[k, 1], side * wo_loc[k, 2]
        if not wz > 0.0:
            tb[k] = -1
            continue
        au, av = ftab[b, 3], ftab[b, 4]
        tb[k] = b
        tq[k, 0] = _G1(True, au, av, wx, wy, wz, 0.0, 0.0, 1.0) / (4.0 * wz)
        tq[k, 1] = 1.0 / (au * au)
        tq[k, 2] = 1.0 / (av * av)
        tq[k, 3] = 1.0 / (math.pi * au * av)
        tq[k, 4] = side


@kernel(inline="always")
def _q_general(itab, ftab, bsdf, frame, wo_loc, tb, tq, k, Dx, Dy, Dz, d2, bn):
    """The same term for any BSDF: its pdf in ``x_k``'s local frame. GGX with visible normals
    (the pr_* glossy materials) from the per-technique constants of :func:`_technique_consts`:
    the half vector unnormalised (``dist·(ω_o + ω)``), one square root and two divisions."""
    if not d2 > 0:
        return 0.0
    row = tb[k]
    if row == -1:
        return 0.0
    dist = math.sqrt(d2)
    if row >= 0:
        sd = tq[k, 4]
        lx = frame[k, 0, 0] * Dx + frame[k, 0, 1] * Dy + frame[k, 0, 2] * Dz
        ly = frame[k, 1, 0] * Dx + frame[k, 1, 1] * Dy + frame[k, 1, 2] * Dz
        lz = sd * (frame[k, 2, 0] * Dx + frame[k, 2, 1] * Dy + frame[k, 2, 2] * Dz)
        if not lz > 0.0:
            return 0.0
        wx, wy, wz = wo_loc[k, 0], wo_loc[k, 1], sd * wo_loc[k, 2]
        hx, hy, hz = wx * dist + lx, wy * dist + ly, wz * dist + lz
        if not (wx * hx + wy * hy + wz * hz > 0.0 and lx * hx + ly * hy + lz * hz > 0.0):
            return 0.0
        hn2 = hx * hx + hy * hy + hz * hz
        t = hx * hx * tq[k, 1] + hy * hy * tq[k, 2] + hz * hz
        # D(h/|h|) = 1 / (π α_u α_v (t/|h|²)²); Mitsuba drops D where D·cos θ_h <= 1e-20.
        D = tq[k, 3] * hn2 * hn2 / (t * t)
        if not D * D * hz * hz > 1e-40 * hn2:
            return 0.0
        return D * tq[k, 0] * bn / (dist * d2)
    ux, uy, uz = Dx / dist, Dy / dist, Dz / dist
    lx = frame[k, 0, 0] * ux + frame[k, 0, 1] * uy + frame[k, 0, 2] * uz
    ly = frame[k, 1, 0] * ux + frame[k, 1, 1] * uy + frame[k, 1, 2] * uz
    lz = frame[k, 2, 0] * ux + frame[k, 2, 1] * uy + frame[k, 2, 2] * uz
    _, _, _, p = _eval_local(itab, ftab, bsdf[k], wo_loc[k, 0], wo_loc[k, 1], wo_loc[k, 2], lx, ly, lz, False)
    return p * bn / dist / d2


@kernel(inline="always")
def _f_closed(kinds, albedo, b, nx, ny, nz, ix, iy, iz, ox, oy, oz):
    """``SceneBSDF.eval_pdf``'s closed form ``f·|cos θo|`` of a cosine-only BSDF; the last value is
    False for any other BSDF (then use :func:`_eval_x` / :func:`_suffix_R`)."""
    kd = kinds[b]
    if kd == 0:
        return 0.0, 0.0, 0.0, False
    ci = nx * ix + ny * iy + nz * iz
    co = nx * ox + ny * oy + nz * oz
    ok = (ci > 0 and co > 0) if kd == 1 else ci * co > 0
    if not ok:
        return 0.0, 0.0, 0.0, True
    p = abs(co) / math.pi
    return albedo[b, 0] * p, albedo[b, 1] * p, albedo[b, 2] * p, True


@kernel(_nrt=False)
def _frames_into(ns, wo, frame, wo_loc, cos_i, r0, r1):
    """Records ``r0 ≤ k < r1``: the local shading frame (rows ``s, t, n``, Mitsuba's
    ``coordinate_system``), ``ω_o`` in it and ``cos θ_o``."""
    for k in range(r0, r1):
        nx, ny, nz = ns[k, 0], ns[k, 1], ns[k, 2]
        sx, sy, sz, tx, ty, tz = build_frame1(nx, ny, nz)
        frame[k, 0, 0], frame[k, 0, 1], frame[k, 0, 2] = sx, sy, sz
        frame[k, 1, 0], frame[k, 1, 1], frame[k, 1, 2] = tx, ty, tz
        frame[k, 2, 0], frame[k, 2, 1], frame[k, 2, 2] = nx, ny, nz
        wx, wy, wz = wo[k, 0], wo[k, 1], wo[k, 2]
        wo_loc[k, 0] = sx * wx + sy * wy + sz * wz
        wo_loc[k, 1] = tx * wx + ty * wy + tz * wz
        c = nx * wx + ny * wy + nz * wz
        wo_loc[k, 2] = c
        cos_i[k] = c


class PassTwoRecords:
    """Record arrays and BSDF tables in the layout the kernels take (C-contiguous)."""

    def __init__(self, rec, bsdf):
        c = np.ascontiguousarray
        self.itab, self.ftab = bsdf.kernel_table
        self.kinds = c(np.zeros(len(self.itab), np.int8) if bsdf.pdf_kinds is None else bsdf.pdf_kinds)
        self.albedo = c(np.zeros((len(self.itab), 3)) if bsdf.kernel_albedo is None else bsdf.kernel_albedo)
        for name in ("x", "n_s", "n_g", "wo", "wi", "t", "f_wi", "z", "z_ng", "z_ns", "nee_wo", "nee_w",
                     "cont_wo", "cont_L", "L_hat", "pdf_wi"):
            setattr(self, name, c(getattr(rec, name), np.float64))
        self.bsdf = c(rec.bsdf, np.int64)
        self.z_bsdf = c(rec.z_bsdf, np.int64)
        n = len(self.n_s)
        self.frame, self.wo_loc, self.cos_i = np.empty((n, 3, 3)), np.empty((n, 3)), np.empty(n)
        run_threads(_frames_into, [(self.n_s, self.wo, self.frame, self.wo_loc, self.cos_i, a, b)
                                   for a, b in _spans(n, _parts(n, 16384))])
        self.tb, self.tq = np.empty(len(self.bsdf), np.int64), np.zeros((len(self.bsdf), 5))
        _technique_consts(self.itab, self.ftab, self.kinds, self.bsdf, self.wo_loc, self.tb, self.tq)
