"""Application "photon_planes" (paper §6): single scattering with photon planes.

Baselines (``baselines/photon_planes.py``): the eq. 26 analytic orientation weight (the baseline
every table's ratios refer to), random orientation without MIS (``CMIS_u``) and discrete MIS over
fixed plane families. Ours (``estimators/photon_planes.py``): SMIS over k = 2 and 4 stratified
orientations, with Jacobian-only pdfs and with the exact pdfs. ``ss_bruteforce``
(``estimators/single_scatter_ref.py``) is the independent cross-check. Budgets are in planes. Each
plane method also has a ``_1spp`` twin (option ``one_spp``).
"""
from __future__ import annotations

from harness.registry import Application, LazyFactory, MethodSpec, register, register_application

APPLICATION = register_application(Application(
    name="photon_planes", title="Photon planes", order=3, default_baseline="pp_analytic",
    budget_unit="planes"))

REQUIRES = frozenset({"medium", "rect_light"})


_METHODS = [
    ("pp_analytic", "baselines.photon_planes", "AnalyticPhotonPlanes", "baseline", None, {},
     "photon planes, closed-form CMIS orientation weight (eq. 26, chord length assumed constant)"),
    ("pp_ualpha", "baselines.photon_planes", "UAlphaPhotonPlanes", "baseline", None, {},
     "photon planes, random orientation, no orientation MIS (CMIS_u)"),
    ("pp_dmis", "baselines.photon_planes", "DiscreteMISPhotonPlanes", "baseline", None, {},
     "photon planes, balance heuristic over u-aligned, v-aligned and light-translated planes"),
    ("pp_smis_jacobian_k2", "estimators.photon_planes", "SMISJacobianPhotonPlanes", "ours", "pp_analytic",
     {"k": 2}, "SMIS over 2 stratified orientations, Jacobian-only pdfs"),
    ("pp_smis_jacobian_k4", "estimators.photon_planes", "SMISJacobianPhotonPlanes", "ours", "pp_analytic",
     {"k": 4}, "SMIS over 4 stratified orientations, Jacobian-only pdfs"),
    ("pp_smis_all_k2", "estimators.photon_planes", "SMISAllPhotonPlanes", "ours", "pp_analytic",
     {"k": 2}, "SMIS over 2 stratified orientations, exact pdfs with the true chord lengths"),
    ("pp_smis_all_k4", "estimators.photon_planes", "SMISAllPhotonPlanes", "ours", "pp_analytic",
     {"k": 4}, "SMIS over 4 stratified orientations, exact pdfs with the true chord lengths"),
    ("ss_bruteforce", "estimators.single_scatter_ref", "BruteForceSingleScatter", "reference", None,
     {"samples_scale": 1.0 / 64.0},
     "brute-force single scattering (distance sampling + MIS light/phase sampling); "
     "budgets in planes are converted to spp at 64 planes per spp"),
]

# The same plane methods in 1-spp mode (all planes against one camera ray per pixel, as the authors'
# code renders Fig. 11): "<name>_1spp", compared with pp_analytic_1spp.
_ONE_SPP = [(f"{name}_1spp", mod, cls, role, None if name == "pp_analytic" else "pp_analytic_1spp",
             {**opts, "one_spp": True}, desc + "; 1-spp mode (one camera ray per pixel for all planes)")
            for name, mod, cls, role, base, opts, desc in _METHODS if name.startswith("pp_")]

SPECS = [register(MethodSpec(name=name, application="photon_planes", factory=LazyFactory(mod, cls), biased=False,
                             requires=REQUIRES, role=role, baseline_of=base, options=opts, description=desc))
         for name, mod, cls, role, base, opts, desc in _METHODS + _ONE_SPP]
