"""Prior methods: plain path tracing, Keller et al. path space filtering, hero wavelength sampling, Deng et al. photon planes."""
