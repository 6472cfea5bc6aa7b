"""Application "path_reuse" (paper §4): SMIS over neighbouring path prefixes vs path space filtering.

Methods: ``psf`` (Keller et al. 2014, the baseline), ``smis_practical`` (ours, biased: assumed
visibility, reused suffix BSDF) and ``smis_exact`` (ours, unbiased), both over per-query balls as in
the paper, and ``smis_practical_groups`` / ``smis_exact_groups``: the same estimators over shared
groups of a jittered hashed grid, whose denominators are computed once per group (O(K) instead of
O(K²) pdfs and shadow rays per pixel). The manifest ``scenes/path_reuse.toml`` also lists ``pt``
(registered by ``harness/apps/pt.py``).
"""
from __future__ import annotations

from harness.registry import Application, LazyFactory, MethodSpec, register, register_application

# Rows without baseline_of (psf) compare with the plain path tracer; ours compare with psf.
APPLICATION = register_application(Application(
    name="path_reuse", title="Path reuse", order=1, default_baseline="pt", budget_unit="spp"))

REQUIRES = frozenset({"surfaces"})

# name, module, class, biased, role, baseline_of, description
_METHODS = [
    ("psf", "baselines.path_space_filtering", "PathSpaceFiltering", True, "baseline", None,
     "path space filtering (Keller et al. 2014): masked average over every in-ball neighbour's path "
     "contribution, r = r0 n^-alpha, normal >= 0.95, same material, diffuse vertices only"),
    ("smis_practical", "estimators.path_reuse", "SMISPractical", True, "ours", "psf",
     "SMIS path reuse (eq. 17), practical: visibility assumed, suffix BSDF reused (biased)"),
    ("smis_exact", "estimators.path_reuse", "SMISExact", False, "ours", "psf",
     "SMIS path reuse (eq. 17), exact: shadow rays for every term, true suffix BSDF (unbiased)"),
    ("smis_practical_groups", "estimators.path_reuse", "SMISPracticalGroups", True, "ours", "psf",
     "SMIS path reuse, practical, over shared hashed-grid groups (O(K) per pixel; biased)"),
    ("smis_exact_groups", "estimators.path_reuse", "SMISExactGroups", False, "ours", "psf",
     "SMIS path reuse, exact, over shared hashed-grid groups (O(K) pdfs and shadow rays per "
     "pixel; unbiased)"),
]

SPECS = [register(MethodSpec(name=name, application="path_reuse", factory=LazyFactory(mod, cls),
                             biased=biased, requires=REQUIRES, role=role, baseline_of=base,
                             description=desc))
         for name, mod, cls, biased, role, base, desc in _METHODS]
