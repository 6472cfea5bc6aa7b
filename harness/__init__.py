"""Runs and measures: method registry, Mitsuba references, sweeps, results store, metrics, reports, CLI."""
from .mitsuba_backend import prepare as _prepare_mitsuba_backend

_prepare_mitsuba_backend()  # before anything imports Dr.Jit, which reads DRJIT_LIBLLVM_PATH then
