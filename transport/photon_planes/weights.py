"""How a method hands its plane weight to the compiled gatherer.

A method's compiled weight is a record type (a ``typing.NamedTuple`` of its parameters) that its
own module registers with :func:`compiled_weight`, naming three jitted functions of that module:

* ``scratch(spec)`` → a float64 array the method may fill per plane;
* ``per_plane(spec, scratch, alpha_u, li, L)`` — once per plane with a hit candidate (``alpha_u``:
  the plane's primary orientation sample, ``li`` its light, ``L`` the :class:`KernelLights`);
* ``per_hit(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz)`` → the
  grey factor ``S`` of a visible hit (``P``: :class:`KernelPlanes`, ``pl`` the plane, ``M``:
  :class:`KernelMedium`, ``uv`` whether it is a ``UV`` plane, ``a`` its plane coordinate along
  ``e0``, ``t_ph`` the photon distance, ``(dx, dy, dz)`` the camera ray, ``J`` the Jacobian,
  ``L0 = ‖e0‖``, ``(cx, cy, cz) = ω_l × ω_e``).

Dispatch is one explicit table, record type → :class:`WeightFunctions`. The gather kernel calls
:func:`weight_scratch`, :func:`weight_plane` and :func:`weight_hit`; when numba types a call, it
looks the record's class up in that table and inlines the registered function, so one kernel is
compiled (and cached on disk, keyed by the record type in its signature) per method, with the
method's formula inlined. Passing the jitted functions as kernel arguments instead would not
survive numba's disk cache across processes (a function-typed argument is keyed by the
dispatcher object of one process). ``handles_uv`` says whether the weight is defined for ``UV``
planes (else a pass with ``UV`` planes is gathered in numpy).
"""
from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba.extending import overload

from ..jit import kernel

__all__ = ["compiled_weight", "weight_functions", "WeightFunctions", "weight_scratch", "weight_plane",
           "weight_hit", "nmax", "fmin", "no_scratch", "no_plane_state", "KernelLights", "KernelPlanes",
           "KernelMedium"]


class KernelLights(NamedTuple):
    """Parallelogram lights as the kernels read them (``transport.photon_planes.LightArrays``)."""

    origin: np.ndarray      # (L, 3)
    u: np.ndarray           # (L, 3)
    v: np.ndarray           # (L, 3)
    n: np.ndarray           # (L, 3)
    ul: np.ndarray          # (L,)
    vl: np.ndarray          # (L,)
    w: np.ndarray           # (L, 3)
    sin: np.ndarray         # (L,)
    cot: np.ndarray         # (L,)
    colw: np.ndarray        # (L, 3) radiance · σ_s


class KernelPlanes(NamedTuple):
    """A pass's planes as the kernels read them (``PlaneSet`` plus the light-end shadow offsets)."""

    origin: np.ndarray      # (N, 3)
    e0: np.ndarray          # (N, 3)
    e1: np.ndarray          # (N, 3)
    omega_l: np.ndarray     # (N, 3)
    len0: np.ndarray        # (N,)
    len1: np.ndarray        # (N,)
    light: np.ndarray       # (N,) int64
    alpha_u: np.ndarray     # (N,)
    is_uv: np.ndarray       # (N,) bool
    t_uv: np.ndarray        # (N,)
    shadow_off: np.ndarray  # (N, 2)


class KernelMedium(NamedTuple):
    """The homogeneous medium (``MediumParams``) as the kernels read it."""

    sigma_t: np.ndarray     # (3,)
    sigma_bar: float
    sigma_uv: float
    g: float
    grey: bool
    isotropic: bool


class WeightFunctions(NamedTuple):
    """What a method registers for its weight record type (module docstring)."""

    scratch: object
    per_plane: object
    per_hit: object
    handles_uv: bool


_REGISTERED: dict[type, WeightFunctions] = {}


def compiled_weight(record, *, scratch, per_plane, per_hit, handles_uv: bool = False):
    """Register a method's weight record type with its three jitted functions (module docstring);
    returns the record type."""
    if record in _REGISTERED:
        raise ValueError(f"the plane weight {record.__name__} is registered twice")
    _REGISTERED[record] = WeightFunctions(scratch, per_plane, per_hit, bool(handles_uv))
    return record


def weight_functions(weight) -> WeightFunctions:
    """The registered functions of the weight record ``weight`` (an instance)."""
    fns = _REGISTERED.get(type(weight))
    if fns is None:
        raise ValueError(f"{type(weight).__name__} is not a registered compiled plane weight "
                         "(transport.photon_planes.weights.compiled_weight)")
    return fns


def _typed_functions(spec) -> WeightFunctions:
    """The registered functions of the record whose numba type is ``spec`` (typing time)."""
    return _REGISTERED[spec.instance_class]


def weight_scratch(spec):
    """The method's per-plane scratch array (compiled code only)."""
    raise NotImplementedError("weight_scratch runs in compiled code only")


def weight_plane(spec, scratch, alpha_u, li, L):
    """The method's per-plane set-up (compiled code only)."""
    raise NotImplementedError("weight_plane runs in compiled code only")


def weight_hit(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    """The method's grey factor ``S`` of one hit (compiled code only)."""
    raise NotImplementedError("weight_hit runs in compiled code only")


@overload(weight_scratch, inline="always")
def _weight_scratch(spec):
    fn = _typed_functions(spec).scratch
    return lambda spec: fn(spec)


@overload(weight_plane, inline="always")
def _weight_plane(spec, scratch, alpha_u, li, L):
    fn = _typed_functions(spec).per_plane
    return lambda spec, scratch, alpha_u, li, L: fn(spec, scratch, alpha_u, li, L)


@overload(weight_hit, inline="always")
def _weight_hit(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
    fn = _typed_functions(spec).per_hit

    def impl(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz):
        return fn(spec, scratch, P, pl, L, li, M, uv, a, t_ph, dx, dy, dz, J, L0, cx, cy, cz)
    return impl


@kernel(inline="always")
def nmax(a, b):
    """``np.maximum`` of two floats (NaN propagates)."""
    if a != a:
        return a
    if b != b:
        return b
    return a if a >= b else b


@kernel(inline="always")
def fmin(a, b):
    """``np.fmin`` of two floats (a NaN is ignored)."""
    if a != a:
        return b
    if b != b:
        return a
    return a if a <= b else b


@kernel(inline="always")
def no_scratch(spec):
    """``scratch`` of a weight without per-plane state."""
    return np.empty((1, 1))


@kernel(inline="always")
def no_plane_state(spec, scratch, alpha_u, li, L):
    """``per_plane`` of a weight without per-plane state."""
    return None
