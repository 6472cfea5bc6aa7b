"""Machinery that SMIS path reuse (``estimators.path_reuse``) and path space filtering
(``baselines.path_space_filtering``) share: pass-1 records (:mod:`.records`, :mod:`.pass1`,
:mod:`.pass1_kernels`), the neighbour gather and clusters (:mod:`.gather_kernels`,
:mod:`.cluster_kernels`), pass 2's per-lane BSDF terms (:mod:`.bsdf_terms`), shadow rays
(:mod:`.shadow_rays`) and the two-stage renderer (:mod:`.renderer`). Each method's combination
lives with its method: ``estimators.path_reuse_ball`` / ``path_reuse_groups`` (SMIS) and
``baselines.path_space_filtering_kernels`` (PSF's masked mean).
"""
