"""Application "pt": the plain path tracer (the "PT" row of every table) on the parity scenes.

Other applications list ``"pt"`` in their manifests' ``methods`` too; which scenes a method runs
on is the manifest's business, not the registry's.
"""
from __future__ import annotations

from harness.registry import Application, LazyFactory, MethodSpec, register, register_application

APPLICATION = register_application(Application(
    name="pt", title="Path tracing", order=0, default_baseline="pt", budget_unit="spp"))

PT = register(MethodSpec(
    name="pt",
    application="pt",
    factory=LazyFactory("baselines.pt", "PathTracer"),
    biased=False,
    requires=frozenset(),
    role="baseline",
    baseline_of=None,
    description="unidirectional path tracer equivalent to Mitsuba's 'path' (NEE + BSDF sampling, "
                "power-heuristic MIS, same max_depth/RR semantics)",
))
