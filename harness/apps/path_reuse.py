"""Application "path_reuse" (paper §4): SMIS over neighbouring path prefixes vs path space filtering.

Methods: ``psf`` (Keller et al. 2014, the baseline), ``smis_practical`` (ours, biased: assumed
visibility, reused suffix BSDF) and ``smis_exact`` (ours, unbiased), both over per-query balls as in
the paper, and ``smis_practical_groups`` / ``smis_exact_groups``: the same estimators over shared
groups of a jittered hashed grid, whose denominators are computed once per group (O(K) instead of
O(K²) pdfs and shadow rays per pixel). The manifest ``scenes/path_reuse.toml`` also lists ``pt``
(registered by ``harness/apps/pt.py``).
"""
from __future__ import annotations

from harness.registry import LazyFactory, MethodSpec, register

PSF = register(MethodSpec(
    name="psf",
    application="path_reuse",
    factory=LazyFactory("baselines.path_space_filtering", "PathSpaceFiltering"),
    biased=True,
    requires=frozenset({"surfaces"}),
    role="baseline",
    description="path space filtering (Keller et al. 2014): masked neighbour average of path "
                "contributions, r = r0 n^-alpha, normal >= 0.95, same material",
))

SMIS_PRACTICAL = register(MethodSpec(
    name="smis_practical",
    application="path_reuse",
    factory=LazyFactory("estimators.path_reuse", "SMISPractical"),
    biased=True,
    requires=frozenset({"surfaces"}),
    role="ours",
    baseline_of="psf",
    description="SMIS path reuse (eq. 17), practical: visibility assumed, suffix BSDF reused (biased)",
))

SMIS_EXACT = register(MethodSpec(
    name="smis_exact",
    application="path_reuse",
    factory=LazyFactory("estimators.path_reuse", "SMISExact"),
    biased=False,
    requires=frozenset({"surfaces"}),
    role="ours",
    baseline_of="psf",
    description="SMIS path reuse (eq. 17), exact: shadow rays for every term, true suffix BSDF (unbiased)",
))




SMIS_PRACTICAL_GROUPS = register(MethodSpec(
    name="smis_practical_groups",
    application="path_reuse",
    factory=LazyFactory("estimators.path_reuse", "SMISPracticalGroups"),
    biased=True,
    requires=frozenset({"surfaces"}),
    role="ours",
    baseline_of="psf",
    description="SMIS path reuse, practical, over shared hashed-grid groups (O(K) per pixel; biased)",
))

SMIS_EXACT_GROUPS = register(MethodSpec(
    name="smis_exact_groups",
    application="path_reuse",
    factory=LazyFactory("estimators.path_reuse", "SMISExactGroups"),
    biased=False,
    requires=frozenset({"surfaces"}),
    role="ours",
    baseline_of="psf",
    description="SMIS path reuse, exact, over shared hashed-grid groups (O(K) pdfs and shadow rays per "
                "pixel; unbiased)",
))
