"""Application "spectral" (paper §5): wavelength sampling for spectral rendering.

The paper's methods: single-wavelength *Uniform* and *SpectralIS*, *HeroMIS* (Eq. 19; hero from
p(λ), and Wilkie et al.'s uniform hero as ``hero_uniform``),
and ours *SMIS* (stratified), *SMIS_i* (independent) and *CMIS* (the CMIS balance heuristic, its
marginal over a 512-node quadrature). Beyond the paper: ``*_adaptive`` variants whose p(λ)
weights the light mixture by a pilot's per-light image contributions instead of the power.
"""
from __future__ import annotations

from harness.registry import Application, LazyFactory, MethodSpec, register, register_application

# No single baseline is best on every scene, so each row compares with the strongest baseline of
# its cell; chroma SMAPE measures the colour noise the application is about. Scenes with Cauchy
# dispersion choose the Python "dispersive" BSDF reference (Mitsuba has none).
APPLICATION = register_application(Application(
    name="spectral", title="Spectral rendering", order=2, default_baseline="hero_mis",
    budget_unit="spp", ratio_to="strongest", extra_metrics=("smape_chroma",), reference_variant="spectral",
    reference_plugins={"dispersive": LazyFactory("harness.spectral_refs", "get_reference")}))


_METHODS = [
    ("spec_uniform", "baselines.spectral", "SpectralUniform", "baseline", None,
     "one wavelength per path, uniform on [360, 830] nm"),
    ("spec_is", "baselines.spectral", "SpectralIS", "baseline", None,
     "one wavelength per path from p(λ) ∝ CIE response × light spectra"),
    ("hero_mis", "baselines.spectral", "HeroMIS", "baseline", None,
     "hero wavelength from p(λ), 3 more rotated in λ, spectral MIS (Eq. 19; the paper's HeroMIS)"),
    ("hero_uniform", "baselines.spectral", "HeroMISUniform", "baseline", None,
     "hero wavelength uniform on [360, 830] nm (Wilkie et al. 2014's default), otherwise hero_mis"),
    ("spec_smis", "estimators.spectral", "SpectralSMIS", "ours", "hero_mis",
     "SMIS over 4 stratified wavelengths from p(λ) (paper §5)"),
    ("spec_smis_i", "estimators.spectral", "SpectralSMISIndependent", "ours", "hero_mis",
     "SMIS over 4 independent wavelengths from p(λ)"),
    ("spec_cmis", "estimators.spectral", "SpectralCMIS", "ours", "hero_mis",
     "brute-force CMIS: 4 evaluated wavelengths, marginal p̄(x̄) by a 512-node quadrature"),
    ("spec_is_adaptive", "baselines.spectral", "SpectralISAdaptive", "baseline", None,
     "spec_is with p(λ)'s light mixture weighted by a pilot's per-light image contributions"),
    ("hero_mis_adaptive", "baselines.spectral", "HeroMISAdaptive", "baseline", None,
     "hero_mis with its hero from the adaptive (pilot-weighted) p(λ)"),
    ("spec_smis_adaptive", "estimators.spectral", "SpectralSMISAdaptive", "ours", "hero_mis_adaptive",
     "spec_smis with the adaptive p(λ): light mixture weighted by a pilot (beyond the paper)"),
]

SPECS = [register(MethodSpec(name=name, application="spectral", factory=LazyFactory(mod, cls), biased=False,
                             requires=frozenset(), role=role, baseline_of=base, description=desc))
         for name, mod, cls, role, base, desc in _METHODS]
