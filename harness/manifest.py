"""Scene manifests: which scenes exist, which methods run on them, and the budgets of each profile.

One TOML file per application, ``scenes/<application>.toml``; an optional ``scenes/profiles.toml``
holds global defaults per profile (seeds, jobs, a time limit). Schema of a manifest entry::

    [scene.cbox_diffuse]                  # entry name, unique across all manifests
    file = "pt/cbox_diffuse.xml"          # relative to scenes/; declares $width / $height
    application = "pt"                    # a harness/apps/<application>.py
    methods = ["pt"]                      # optional; default: every registered method of the application
    method_options = { pt = { } }         # optional per-method factory options
    tuned = "path_reuse/tuned.toml"       # optional: options chosen by a parameter search (below)
    reference = { variant = "rgb", integrator = { type = "path", max_depth = 8 } }  # optional;
                                          # plugin = NAME: one of the application's reference_plugins
    params = { }                          # extra $param values for the XML

    [scene.cbox_diffuse.profile.quick]
    resolution = [64, 64]                 # [width, height]; passed to the XML as $width / $height
    reference_spp = 1024
    samples = [4, 16]                     # equal-sample budgets in the application's budget unit
    seconds = [1.0, 2.0]                  # equal-time budgets
    seeds = 3                             # optional; else profiles.toml, else 3

``scenes/profiles.toml``::

    [profile.quick]
    seeds = 3
    jobs = 2                              # default worker count (CLI --jobs overrides)
    time_limit_minutes = 15               # the runner warns when its plan is longer
    reference_passes = 8

A ``tuned`` file (relative to scenes/, e.g. written by ``benchmarks/tune_path_reuse.py``) holds
``[scene.<entry>.<method>]`` tables of options, merged under the entry's ``method_options`` (those
win), and a ``[calibration]`` table whose one-line summary is passed to each tuned method as its
``calibration`` option, so that results and reports record where the values came from.

A malformed file raises ``ValueError`` naming the file, the entry and the key.
"""
from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from .registry import application_names, get_application

__all__ = ["ProfileSettings", "SceneEntry", "Manifest", "load_manifests", "DEFAULT_SCENES_DIR",
           "MIN_SEEDS"]

DEFAULT_SCENES_DIR = Path(__file__).resolve().parent.parent / "scenes"
PROFILES_FILE = "profiles.toml"
MIN_SEEDS = 3  # error bars need at least three seeds

_ENTRY_KEYS = {"file", "application", "methods", "method_options", "reference", "params", "profile", "tuned"}
_PROFILE_KEYS = {"resolution", "reference_spp", "reference_passes", "samples", "seconds", "seeds"}
_REFERENCE_KEYS = {"variant", "integrator", "spp", "passes", "plugin"}
_GLOBAL_PROFILE_KEYS = {"seeds", "jobs", "time_limit_minutes", "reference_passes", "root_seed"}


@dataclass(frozen=True)
class ProfileSettings:
    """The budgets of one scene in one profile.

    Attributes
    ----------
    name : str
        Profile name (``"quick"``, ``"paper"``).
    resolution : tuple[int, int]
        ``(width, height)`` of the film.
    reference_spp : int
        Samples per pixel of the Mitsuba reference.
    reference_passes : int
        Independent passes of the reference (its variance comes from their spread).
    samples : tuple[int, ...]
        Equal-sample budgets.
    seconds : tuple[float, ...]
        Equal-time budgets.
    seeds : int
        Seeds per (method, budget); at least :data:`MIN_SEEDS` unless a test asks for fewer.
    """

    name: str
    resolution: tuple[int, int]
    reference_spp: int
    reference_passes: int = 8
    samples: tuple[int, ...] = ()
    seconds: tuple[float, ...] = ()
    seeds: int = MIN_SEEDS

    def budgets(self) -> list[tuple[str, float]]:
        """Every ``(kind, value)`` budget: equal-sample first, then equal-time."""
        return ([("samples", float(s)) for s in self.samples]
                + [("seconds", float(s)) for s in self.seconds])


@dataclass(frozen=True)
class SceneEntry:
    """One ``[scene.<name>]`` entry of a manifest.

    Attributes
    ----------
    name, application : str
    file : pathlib.Path
        Absolute path of the scene XML.
    manifest : pathlib.Path
        The TOML file the entry came from (for error messages).
    methods : tuple[str, ...] or None
        Methods to run; None means every registered method of the application that applies.
    method_options : dict[str, dict]
    reference : dict
        ``variant`` (``"rgb"`` or ``"spectral"``), optional ``integrator`` override dict and
        ``plugin``, one of the application's ``reference_plugins``.
    params : dict
        Extra ``$param`` values for the XML (``width``/``height`` come from the profile).
    profiles : dict[str, ProfileSettings]
    """

    name: str
    application: str
    file: Path
    manifest: Path
    methods: tuple[str, ...] | None = None
    method_options: dict = field(default_factory=dict)
    reference: dict = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    profiles: dict = field(default_factory=dict)

    def profile(self, name: str) -> ProfileSettings:
        try:
            return self.profiles[name]
        except KeyError:
            raise ValueError(f"{self.manifest}: [scene.{self.name}] has no profile {name!r}; "
                             f"valid: {sorted(self.profiles)}") from None

    def scene_params(self, profile: ProfileSettings) -> dict:
        """The ``$param`` values of the XML for a profile: ``params`` plus width/height."""
        w, h = profile.resolution
        return {**self.params, "width": int(w), "height": int(h)}


@dataclass
class Manifest:
    """Every scene entry of every manifest plus the global profile defaults."""

    scenes: dict[str, SceneEntry]
    profile_defaults: dict[str, dict]
    scenes_dir: Path

    def scene(self, name: str) -> SceneEntry:
        try:
            return self.scenes[name]
        except KeyError:
            raise ValueError(f"unknown scene {name!r}; valid: {sorted(self.scenes)}") from None

    def profile_names(self) -> list[str]:
        names = set(self.profile_defaults)
        for e in self.scenes.values():
            names.update(e.profiles)
        return sorted(names)

    def defaults(self, profile: str) -> dict:
        return dict(self.profile_defaults.get(profile, {}))

    def select(self, profile: str, *, scenes: list[str] | None = None,
               applications: list[str] | None = None) -> list[SceneEntry]:
        """The scene entries to run for ``profile``, filtered by name and application.

        Raises ``ValueError`` for an unknown scene name or a named scene without that profile.
        Unnamed scenes without the profile are left out.
        """
        if scenes:
            chosen = [self.scene(s) for s in scenes]
            for e in chosen:
                e.profile(profile)
        else:
            chosen = [e for e in self.scenes.values() if profile in e.profiles]
        if applications:
            bad = set(applications) - set(application_names())
            if bad:
                raise ValueError(f"unknown application(s) {sorted(bad)}; valid: {list(application_names())}")
            chosen = [e for e in chosen if e.application in applications]
        return chosen


# ----- Validation helpers -----
def _where(path: Path, entry: str | None, key: str | None = None) -> str:
    s = str(path)
    if entry is not None:
        s += f": [{entry}]"
    if key is not None:
        s += f" key {key!r}"
    return s


def _check_keys(d: dict, valid: set, path: Path, entry: str) -> None:
    unknown = set(d) - valid
    if unknown:
        raise ValueError(f"{_where(path, entry)} has unknown key(s) {sorted(unknown)}; "
                         f"valid: {sorted(valid)}")


def check_pos_int(v: Any, label: str) -> int:
    """``v`` as an int if it is a positive integer, else ``ValueError`` naming ``label``."""
    if isinstance(v, bool) or not isinstance(v, int) or v < 1:
        raise ValueError(f"{label} must be a positive integer, got {v!r}")
    return int(v)


def check_pos_float(v: Any, label: str) -> float:
    """``v`` as a float if it is a positive finite number, else ``ValueError`` naming ``label``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not (v > 0 and math.isfinite(v)):
        raise ValueError(f"{label} must be a positive finite number, got {v!r}")
    return float(v)


def check_resolution(res: Any, label: str) -> tuple[int, int]:
    """``[width, height]`` of positive integers, else ``ValueError`` naming ``label``."""
    if (not isinstance(res, (list, tuple)) or len(res) != 2
            or any(isinstance(x, bool) or not isinstance(x, int) or x < 1 for x in res)):
        raise ValueError(f"{label} must be [width, height] of positive integers, got "
                         f"{list(res) if isinstance(res, tuple) else res!r}")
    return int(res[0]), int(res[1])


def check_reference_spp(spp: Any, passes: int, label: str) -> int:
    """A reference's spp: a positive multiple of its independent passes (each renders spp/passes)."""
    spp = check_pos_int(spp, label)
    if spp % passes:
        raise ValueError(f"{label} must be a multiple of the reference passes ({passes}), "
                         f"got {spp}")
    return spp


def _pos_int(v: Any, path: Path, entry: str, key: str) -> int:
    return check_pos_int(v, _where(path, entry, key))


def _pos_float(v: Any, path: Path, entry: str, key: str) -> float:
    return check_pos_float(v, _where(path, entry, key))


def _known_mitsuba_integrator(name: str) -> bool:
    """Whether Mitsuba ships an integrator plugin of that name (a compiled plugin library or one
    of its Python integrators); True when Mitsuba's files cannot be located (no check).

    The folder comes from the installed distribution, not from the module: once imported,
    ``mitsuba`` is a variant module without a package path."""
    from importlib import metadata
    try:
        root = Path(metadata.distribution("mitsuba").locate_file("mitsuba"))
    except metadata.PackageNotFoundError:
        return True
    if not (root / "plugins").is_dir():
        return True
    return ((root / "plugins" / f"{name}.so").is_file()
            or (root / "python" / "ad" / "integrators" / f"{name}.py").is_file())


def _table(v: Any, path: Path, entry: str, key: str) -> dict:
    if not isinstance(v, dict):
        raise ValueError(f"{_where(path, entry, key)} must be a table, got {v!r}")
    return v


def _parse_profile(name: str, d: Any, defaults: dict, path: Path, entry: str) -> ProfileSettings:
    where = f"{entry}.profile.{name}"
    d = _table(d, path, f"{entry}.profile", name)
    _check_keys(d, _PROFILE_KEYS, path, where)
    for req in ("resolution", "reference_spp"):
        if req not in d:
            raise ValueError(f"{_where(path, where, req)} is missing")
    res = d["resolution"]
    if not isinstance(res, list):
        raise ValueError(f"{_where(path, where, 'resolution')} must be [width, height] of positive "
                         f"integers, got {res!r}")
    res = check_resolution(res, _where(path, where, "resolution"))
    samples = d.get("samples", [])
    seconds = d.get("seconds", [])
    for key, vals in (("samples", samples), ("seconds", seconds)):
        if not isinstance(vals, list):
            raise ValueError(f"{_where(path, where, key)} must be a list, got {vals!r}")
    samples = tuple(_pos_int(v, path, where, "samples") for v in samples)
    seconds = tuple(_pos_float(v, path, where, "seconds") for v in seconds)
    if not samples and not seconds:
        raise ValueError(f"{_where(path, where)} needs at least one budget in 'samples' or 'seconds'")
    seeds = _pos_int(d.get("seeds", defaults.get("seeds", MIN_SEEDS)), path, where, "seeds")
    if seeds < MIN_SEEDS:
        raise ValueError(f"{_where(path, where, 'seeds')} must be >= {MIN_SEEDS} (error bars), "
                         f"got {seeds}")
    passes = _pos_int(d.get("reference_passes", defaults.get("reference_passes", 8)),
                      path, where, "reference_passes")
    ref_spp = check_reference_spp(d["reference_spp"], passes, _where(path, where, "reference_spp"))
    return ProfileSettings(name=name, resolution=res, reference_spp=ref_spp,
                           reference_passes=passes, samples=samples, seconds=seconds, seeds=seeds)


def _parse_entry(name: str, d: Any, path: Path, scenes_dir: Path,
                 profile_defaults: dict, tuned: bool = True) -> SceneEntry:
    entry = f"scene.{name}"
    d = _table(d, path, "scene", name)
    _check_keys(d, _ENTRY_KEYS, path, entry)
    for req in ("file", "application", "profile"):
        if req not in d:
            raise ValueError(f"{_where(path, entry, req)} is missing")
    if not isinstance(d["file"], str):
        raise ValueError(f"{_where(path, entry, 'file')} must be a string, got {d['file']!r}")
    file = (scenes_dir / d["file"]).resolve()
    if not file.is_file():
        raise ValueError(f"{_where(path, entry, 'file')}: scene file {str(file)!r} does not exist")
    app = d["application"]
    if app not in application_names():
        raise ValueError(f"{_where(path, entry, 'application')} is {app!r}; "
                         f"valid: {list(application_names())}")
    methods = d.get("methods")
    if methods is not None:
        if not isinstance(methods, list) or not methods or not all(isinstance(m, str) for m in methods):
            raise ValueError(f"{_where(path, entry, 'methods')} must be a non-empty list of method "
                             f"names, got {methods!r}")
        if len(set(methods)) != len(methods):
            raise ValueError(f"{_where(path, entry, 'methods')} lists a method twice: {methods!r}")
        methods = tuple(methods)
    mopts = _table(d.get("method_options", {}), path, entry, "method_options")
    for m, o in mopts.items():
        _table(o, path, entry, f"method_options.{m}")
        if methods is not None and m not in methods:
            raise ValueError(f"{_where(path, entry, f'method_options.{m}')}: method {m!r} is not in "
                             f"'methods' {list(methods)}")
    if "tuned" in d and tuned:
        for m, o in _tuned_options(d["tuned"], name, methods, path, scenes_dir).items():
            mopts[m] = {**o, **mopts.get(m, {})}
    ref = _table(d.get("reference", {}), path, entry, "reference")
    _check_keys(ref, _REFERENCE_KEYS, path, f"{entry}.reference")
    variant = ref.get("variant", "rgb")
    if variant not in ("rgb", "spectral"):
        raise ValueError(f"{_where(path, entry, 'reference.variant')} is {variant!r}; "
                         f"valid: 'rgb', 'spectral'")
    if "plugin" in ref:
        try:
            get_application(app).reference_hook(ref["plugin"])
        except ValueError as e:
            raise ValueError(f"{_where(path, entry, 'reference.plugin')}: {e}") from None
    if "integrator" in ref:
        integ = _table(ref["integrator"], path, entry, "reference.integrator")
        if "type" not in integ:
            raise ValueError(f"{_where(path, entry, 'reference.integrator.type')} is missing")
        if not isinstance(integ["type"], str) or not _known_mitsuba_integrator(integ["type"]):
            raise ValueError(f"{_where(path, entry, 'reference.integrator.type')} is "
                             f"{integ['type']!r}: Mitsuba has no integrator of that name")
    params = _table(d.get("params", {}), path, entry, "params")
    for k in ("width", "height"):
        if k in params:
            raise ValueError(f"{_where(path, entry, f'params.{k}')}: width/height come from the "
                             f"profile's 'resolution'")
    profs = _table(d["profile"], path, entry, "profile")
    if not profs:
        raise ValueError(f"{_where(path, entry, 'profile')} defines no profile")
    profiles = {p: _parse_profile(p, pd, profile_defaults.get(p, {}), path, entry)
                for p, pd in profs.items()}
    return SceneEntry(name=name, application=app, file=file, manifest=path, methods=methods,
                      method_options={m: dict(o) for m, o in mopts.items()},
                      reference={"variant": variant, **{k: v for k, v in ref.items()
                                                        if k != "variant"}},
                      params=dict(params), profiles=profiles)


def _tuned_options(rel: Any, name: str, methods, path: Path, scenes_dir: Path) -> dict:
    """``{method: options}`` of entry ``name`` from its ``tuned`` file, each with a ``calibration``
    string summarising the file's ``[calibration]`` table (root seed, seeds, the file)."""
    where = _where(path, f"scene.{name}", "tuned")
    if not isinstance(rel, str):
        raise ValueError(f"{where} must be a string, got {rel!r}")
    file = (scenes_dir / rel).resolve()
    if not file.is_file():
        raise ValueError(f"{where}: tuned file {str(file)!r} does not exist")
    d = _read_toml(file)
    cal = d.get("calibration")
    if not isinstance(cal, dict) or "root_seed" not in cal or "seeds" not in cal:
        raise ValueError(f"{file}: [calibration] with root_seed and seeds is missing")
    per = d.get("scene", {}).get(name)
    if not isinstance(per, dict):
        raise ValueError(f"{where}: {file} has no [scene.{name}] table")
    note = (f"tuned ({rel}) on calibration seeds 0..{int(cal['seeds']) - 1} of root seed {cal['root_seed']}, "
            f"which no reported run uses")
    out = {}
    for m, o in per.items():
        if not isinstance(o, dict):
            continue                                   # only tables name methods
        if methods is not None and m not in methods:
            raise ValueError(f"{file}: [scene.{name}.{m}]: method {m!r} is not in 'methods' {list(methods)}")
        out[m] = {k: v for k, v in o.items() if k != "score"} | {"calibration": note}
    return out


def _read_toml(path: Path) -> dict:
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise ValueError(f"{path}: invalid TOML: {e}") from None


def _parse_profile_defaults(path: Path) -> dict[str, dict]:
    if not path.is_file():
        return {}
    d = _read_toml(path)
    _check_keys(d, {"profile"}, path, "top level")
    out = {}
    for name, pd in _table(d.get("profile", {}), path, "top level", "profile").items():
        where = f"profile.{name}"
        pd = _table(pd, path, "profile", name)
        _check_keys(pd, _GLOBAL_PROFILE_KEYS, path, where)
        clean = {}
        for k in ("seeds", "jobs", "reference_passes"):
            if k in pd:
                clean[k] = _pos_int(pd[k], path, where, k)
        if "root_seed" in pd:
            v = pd["root_seed"]
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"{_where(path, where, 'root_seed')} must be a non-negative "
                                 f"integer, got {v!r}")
            clean["root_seed"] = v
        if "time_limit_minutes" in pd:
            clean["time_limit_minutes"] = _pos_float(pd["time_limit_minutes"], path, where,
                                                     "time_limit_minutes")
        if clean.get("seeds", MIN_SEEDS) < MIN_SEEDS:
            raise ValueError(f"{_where(path, where, 'seeds')} must be >= {MIN_SEEDS} (error bars), "
                             f"got {clean['seeds']}")
        out[name] = clean
    return out


def load_manifests(scenes_dir: Path | str | None = None, *, tuned: bool = True) -> Manifest:
    """Read and validate every ``scenes/*.toml`` manifest and ``scenes/profiles.toml``.

    Parameters
    ----------
    scenes_dir : path, optional
        Directory holding the manifests (default: the repository's ``scenes/``).
    tuned : bool, default True
        Merge the entries' ``tuned`` files (False: the parameter search itself, which writes them).

    Returns
    -------
    Manifest

    Raises
    ------
    ValueError
        A malformed file; the message names the file, the entry and the key.
    """
    scenes_dir = Path(scenes_dir) if scenes_dir is not None else DEFAULT_SCENES_DIR
    if not scenes_dir.is_dir():
        raise ValueError(f"scenes directory {scenes_dir} "
                         f"{'is not a directory' if scenes_dir.exists() else 'does not exist'}")
    if not any(p.name != PROFILES_FILE for p in scenes_dir.glob("*.toml")):
        raise ValueError(f"scenes directory {scenes_dir} holds no scene manifest (*.toml)")
    profile_defaults = _parse_profile_defaults(scenes_dir / PROFILES_FILE)
    scenes: dict[str, SceneEntry] = {}
    for path in sorted(scenes_dir.glob("*.toml")):
        if path.name == PROFILES_FILE:
            continue
        d = _read_toml(path)
        _check_keys(d, {"scene"}, path, "top level")
        for name, ed in _table(d.get("scene", {}), path, "top level", "scene").items():
            e = _parse_entry(name, ed, path, scenes_dir, profile_defaults, tuned)
            if name in scenes:
                raise ValueError(f"{_where(path, f'scene.{name}')}: scene name {name!r} is already "
                                 f"defined in {scenes[name].manifest}")
            scenes[name] = e
    return Manifest(scenes=scenes, profile_defaults=profile_defaults, scenes_dir=scenes_dir)


#: The command-line flag of each overridable profile field (for error messages).
OVERRIDE_FLAGS = {"resolution": "--resolution", "samples": "--samples", "seconds": "--seconds",
                  "reference_spp": "--reference-spp"}


def override_profile(p: ProfileSettings, **overrides) -> ProfileSettings:
    """A copy of ``p`` with the given fields replaced (None values are ignored); CLI overrides.

    Every value goes through the checks the manifest's own values pass; a bad one raises
    ``ValueError`` naming its command-line flag, before any work starts.
    """
    clean = {k: v for k, v in overrides.items() if v is not None}
    flag = lambda k: OVERRIDE_FLAGS.get(k, k)  # noqa: E731
    for k in ("samples", "seconds"):
        if k in clean:
            check = check_pos_int if k == "samples" else check_pos_float
            clean[k] = tuple(check(v, flag(k)) for v in clean[k])
    if "resolution" in clean:
        clean["resolution"] = check_resolution(tuple(clean["resolution"]), flag("resolution"))
    out = replace(p, **clean)
    if "reference_spp" in clean:
        check_reference_spp(clean["reference_spp"], out.reference_passes, flag("reference_spp"))
    return out
