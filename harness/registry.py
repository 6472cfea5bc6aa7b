"""Registry of applications and methods: every estimator and baseline under a stable name.

Each ``harness/apps/<application>.py`` declares its :class:`Application` record (title, default
baseline, budget unit, extra metrics, reference plugins) with :func:`register_application` and
its methods with :func:`register`; :func:`load_all` imports those modules. The harness reads every
per-application policy from these records, never from the application's name. Names are looked
up here; a bad name raises a ``ValueError`` that lists the valid choices.
"""
from __future__ import annotations

import importlib
import pkgutil
from dataclasses import dataclass, field
from typing import Any, Callable

#: Units a budget may be counted in (a table states its application's unit in every header).
BUDGET_UNITS = ("spp", "planes")
#: Metrics of :func:`harness.runner.score` an application may add to its tables beside SMAPE.
EXTRA_METRICS = ("smape_chroma",)
#: How rows without ``baseline_of`` pick the baseline their ratio refers to.
RATIO_POLICIES = ("default", "strongest")


@dataclass(frozen=True)
class LazyFactory:
    """``LazyFactory("estimators.spectral", "SpectralSMIS")(**options)`` imports the class only when
    a method is made, so importing the registry does not import the transport core; it pickles by
    value (two strings), so specs travel to any worker."""

    module: str
    cls: str

    def __call__(self, *args, **options):
        return getattr(importlib.import_module(self.module), self.cls)(*args, **options)


@dataclass(frozen=True)
class Application:
    """One application of the benchmark, declared once in ``harness/apps/<name>.py``.

    Attributes
    ----------
    name : str
        The manifests' ``application`` value, e.g. ``"path_reuse"``.
    title : str
        Heading of the application on the results page.
    order : int
        Position of the application in listings and on the results page.
    default_baseline : str
        The baseline whose SMAPE a row without ``baseline_of`` is divided by (role "baseline"
        rows included; role "reference" rows get no ratio).
    budget_unit : str
        What the application's budgets count (:data:`BUDGET_UNITS`), named in every table.
    ratio_to : str
        ``"default"``: rows compare with ``default_baseline``; ``"strongest"``: with the baseline
        of lowest mean SMAPE in the row's cell (spectral, where no single baseline is best).
    extra_metrics : tuple[str, ...]
        Metrics (:data:`EXTRA_METRICS`) the application's tables report beside SMAPE.
    reference_plugins : dict[str, LazyFactory]
        Reference hooks a manifest entry may choose with ``reference = { plugin = NAME }``, each
        ``hook(entry, profile, params) -> (image, variance, meta)``; entries without a plugin get
        the stock Mitsuba reference (:func:`harness.references.stock_reference`).
    reference_variant : str
        Mitsuba variant family (``"rgb"`` or ``"spectral"``) of a reference where no manifest
        names one (``cmis-bench compare``).
    """

    name: str
    title: str
    order: int
    default_baseline: str
    budget_unit: str = "spp"
    ratio_to: str = "default"
    extra_metrics: tuple = ()
    reference_plugins: dict = field(default_factory=dict)
    reference_variant: str = "rgb"

    def reference_hook(self, plugin: str) -> Callable:
        """The hook of ``plugin``; ``ValueError`` naming the valid ones for an unknown name."""
        try:
            return self.reference_plugins[plugin]
        except KeyError:
            raise ValueError(f"application {self.name!r} has no reference plugin {plugin!r}; "
                             f"valid: {sorted(self.reference_plugins)}") from None


@dataclass(frozen=True)
class MethodSpec:
    """A registered method.

    Attributes
    ----------
    name : str
        Stable name, e.g. ``"pt"``, ``"smis_exact"``, ``"hero_mis"``.
    application : str
        A registered :class:`Application`'s name.
    factory : callable
        ``factory(**options) -> transport.ProgressiveRenderer``.
    biased : bool
        Consistent-but-biased (labelled so in every table). The renderer class says the same
        (``biased`` class attribute); :meth:`make` refuses a disagreement.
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
        """Instantiate the method with its default options updated by ``overrides``.

        The registry is the one source of a method's name: the renderer gets ``name`` set to
        the registered one (a class may serve several names, e.g. ``k = 2`` and ``k = 4``). Its
        ``biased`` must equal the registered flag (``ValueError`` otherwise)."""
        renderer = self.factory(**{**self.options, **overrides})
        if hasattr(renderer, "biased") and bool(renderer.biased) != bool(self.biased):
            raise ValueError(f"method {self.name!r} is registered with biased={self.biased} but "
                             f"{type(renderer).__name__}.biased is {renderer.biased}")
        try:
            renderer.name = self.name
        except AttributeError:  # pragma: no cover - a factory returning a frozen object
            pass
        return renderer

    def renderer_class(self) -> type | None:
        """The renderer class the factory makes, or None when the factory is an opaque function."""
        cls = self.factory
        if isinstance(cls, LazyFactory):
            cls = getattr(importlib.import_module(cls.module), cls.cls)
        return cls if isinstance(cls, type) else None

    @property
    def correlates_pixels(self) -> bool:
        """Whether the method's pixels share random numbers within a render (the renderer class's
        ``correlates_pixels``; True, the safe answer, for an opaque factory)."""
        cls = self.renderer_class()
        return True if cls is None else bool(getattr(cls, "correlates_pixels", True))

    def accepted_options(self) -> set[str] | None:
        """The factory options the method accepts (from its renderer class's ``__init__``
        signatures), or None when the factory is an opaque function."""
        cls = self.renderer_class()
        if cls is None:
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
_APPLICATIONS: dict[str, Application] = {}


def register_application(app: Application) -> Application:
    """Declare an application (from its ``harness/apps/<name>.py``); its settings are checked."""
    for value, valid, what in ((app.budget_unit, BUDGET_UNITS, "budget_unit"),
                               (app.ratio_to, RATIO_POLICIES, "ratio_to")):
        if value not in valid:
            raise ValueError(f"application {app.name!r}: unknown {what} {value!r}; "
                             f"valid: {list(valid)}")
    bad = set(app.extra_metrics) - set(EXTRA_METRICS)
    if bad:
        raise ValueError(f"application {app.name!r}: unknown extra metric(s) {sorted(bad)}; "
                         f"valid: {list(EXTRA_METRICS)}")
    return _add_once(_APPLICATIONS, app.name, app, f"application {app.name!r} is declared twice")


def applications() -> dict[str, Application]:
    """Every declared application, in their ``order``."""
    load_all()
    return dict(sorted(_APPLICATIONS.items(), key=lambda kv: (kv[1].order, kv[0])))


def application_names() -> tuple[str, ...]:
    return tuple(applications())


def get_application(name: str) -> Application:
    """The record of application ``name``; ``ValueError`` naming the valid ones."""
    apps = applications()
    try:
        return apps[name]
    except KeyError:
        raise ValueError(f"unknown application {name!r}; valid: {list(apps)}") from None


def __getattr__(name: str):
    if name == "APPLICATIONS":   # the declared applications' names, in order
        return application_names()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def register(spec: MethodSpec) -> MethodSpec:
    if spec.application not in _APPLICATIONS:
        raise ValueError(f"unknown application {spec.application!r}; valid: {list(_APPLICATIONS)}")
    if spec.role not in ("ours", "baseline", "reference"):
        raise ValueError(f"unknown role {spec.role!r}; valid: 'ours', 'baseline', 'reference'")
    return _add_once(_REGISTRY, spec.name, spec, f"method name {spec.name!r} is registered twice")


def _add_once(table: dict, name: str, item, twice: str):
    """``table[name] = item``; an equal item may come again, a different one under a name already
    taken raises ``ValueError(twice)``."""
    old = table.get(name)
    if old is not None and old != item:
        raise ValueError(twice)
    table[name] = item
    return item


def load_all() -> dict[str, MethodSpec]:
    """Import every ``harness.apps`` module so their applications and methods are registered."""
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
    get_application(application)   # unknown -> ValueError
    return [m for m in _REGISTRY.values() if m.application == application]
