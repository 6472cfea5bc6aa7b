"""Method registry: every estimator and baseline under a stable name.

Each application registers its methods in ``harness/apps/<application>.py`` with :func:`register`;
:func:`load_all` imports those modules. Methods are looked up by name; a bad name raises a
``ValueError`` that lists the valid choices.
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any, Callable

APPLICATIONS = ("pt", "path_reuse", "spectral", "photon_planes")


@dataclass(frozen=True)
class LazyFactory:
    """``LazyFactory("estimators.spectral", "SpectralSMIS")(**options)`` imports the class only when
    a method is made, so importing the registry does not import the transport core; it pickles by
    value (two strings), so specs travel to any worker."""

    module: str
    cls: str

    def __call__(self, **options):
        return getattr(importlib.import_module(self.module), self.cls)(**options)


@dataclass(frozen=True)
class MethodSpec:
    """A registered method.

    Attributes
    ----------
    name : str
        Stable name, e.g. ``"pt"``, ``"smis_exact"``, ``"hero_mis"``.
    application : str
        One of :data:`APPLICATIONS`.
    factory : callable
        ``factory(**options) -> transport.ProgressiveRenderer``.
    biased : bool
        Consistent-but-biased (labelled so in every table).
    requires : frozenset[str]
        Scene features the method needs (``Scene.features`` must contain them all), e.g.
        ``{"medium", "rect_light"}`` for photon planes.
    role : str
        ``"ours"`` (an estimator of the paper), ``"baseline"`` (prior work) or ``"reference"``.
    baseline_of : str or None
        For ``role == "ours"``: the baseline its tables report ratios against.
    options : dict
        Default keyword options passed to the factory.
    description : str
        One line for ``cmis-bench list``.
    """

    name: str
    application: str
    factory: Callable[..., Any]
    biased: bool = False
    requires: frozenset = field(default_factory=frozenset)
    role: str = "ours"
    baseline_of: str | None = None
    options: dict = field(default_factory=dict)
    description: str = ""

    def make(self, **overrides):
        """Instantiate the method with its default options updated by ``overrides``."""
        return self.factory(**{**self.options, **overrides})

    def accepted_options(self) -> set[str] | None:
        """The factory options the method accepts (from its renderer class's ``__init__``
        signatures), or None when the factory is an opaque function."""
        cls = self.factory
        if isinstance(cls, LazyFactory):
            cls = getattr(importlib.import_module(cls.module), cls.cls)
        if not isinstance(cls, type):
            return None
        from transport.progressive import accepted_options
        return accepted_options(cls)

    def check_options(self, options: dict, where: str = "") -> None:
        """Raise ``ValueError`` naming any key of ``options`` the method does not accept (and the
        valid ones), before any work starts."""
        valid = self.accepted_options()
        bad = sorted(set(options) - valid) if valid is not None else []
        if bad:
            raise ValueError(f"{where}{': ' if where else ''}method {self.name!r} has no option(s) "
                             f"{bad}; valid: {sorted(valid)}")

    def check_applicable(self, scene_name: str, features) -> None:
        missing = set(self.requires) - set(features)
        if missing:
            raise ValueError(
                f"method {self.name!r} does not apply to scene {scene_name!r}: "
                f"it needs scene feature(s) {sorted(missing)}")


_REGISTRY: dict[str, MethodSpec] = {}


def register(spec: MethodSpec) -> MethodSpec:
    if spec.application not in APPLICATIONS:
        raise ValueError(f"unknown application {spec.application!r}; valid: {list(APPLICATIONS)}")
    if spec.role not in ("ours", "baseline", "reference"):
        raise ValueError(f"unknown role {spec.role!r}; valid: 'ours', 'baseline', 'reference'")
    old = _REGISTRY.get(spec.name)
    if old is not None and old != spec:
        raise ValueError(f"method name {spec.name!r} is registered twice")
    _REGISTRY[spec.name] = spec
    return spec


def load_all() -> dict[str, MethodSpec]:
    """Import every ``harness.apps`` module so their methods are registered."""
    from . import apps
    for mod in pkgutil.iter_modules(apps.__path__):
        importlib.import_module(f"{apps.__name__}.{mod.name}")
    return dict(_REGISTRY)


def get_method(name: str) -> MethodSpec:
    load_all()
    try:
        return _REGISTRY[name]
    except KeyError:
        raise ValueError(f"unknown method {name!r}; valid: {sorted(_REGISTRY)}") from None


def methods_for(application: str) -> list[MethodSpec]:
    load_all()
    if application not in APPLICATIONS:
        raise ValueError(f"unknown application {application!r}; valid: {list(APPLICATIONS)}")
    return [m for m in _REGISTRY.values() if m.application == application]
