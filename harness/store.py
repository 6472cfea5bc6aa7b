"""The results store: one row per finished job, appended atomically; images in a gitignored cache.

Layout under ``root`` (default ``cache/store``)::

    rows/<key>.json          one finished job (succeeded or failed), written to a temp name and
                             ``os.replace``d, so a killed sweep never leaves a partial row
    images/<key>.npz         the job's image (float32, (H, W, 3)), written before its row
    refs/<ref_key>.npz       the reference image (and its variance) the job was scored against
    stale/<key>.json         rows invalidated by a newer scene / method / package version

A job's ``key`` is a hash of everything its result depends on (scene content hash, method name,
version and options, package source hash, reference settings, budget, seed), so a row is valid
exactly when its key is the key the runner computes now; the runner moves rows of the same
identity (profile, scene, method, budget, seed) with another key to ``stale/``. Like asv, failures
are rows too (``status == "failed"`` with the error), so a sweep never dies halfway; the report
reads only this store.
"""
from __future__ import annotations

import hashlib
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Iterable

import numpy as np

__all__ = ["ResultsStore", "API_VERSION", "stable_hash", "package_source_hash", "IDENTITY"]

API_VERSION = 1
DEFAULT_ROOT = Path("cache/store")
IDENTITY = ("profile", "scene", "method", "budget_kind", "budget_value", "seed_index")
_PACKAGES = ("transport", "estimators", "baselines")


def stable_hash(obj: Any, n: int = 16) -> str:
    """Hex digest (``n`` chars) of a JSON-serialisable object, independent of dict order."""
    s = json.dumps(obj, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(s.encode()).hexdigest()[:n]


_PKG_HASH: str | None = None


def package_source_hash(repo_root: Path | None = None) -> str:
    """Hash of the source of ``transport/``, ``estimators/`` and ``baselines/`` (every ``*.py``).

    Any edit of the shared core or of a method changes it and so invalidates every stored row.
    Computed once per process.
    """
    global _PKG_HASH
    if _PKG_HASH is not None and repo_root is None:
        return _PKG_HASH
    root = repo_root or Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for f in sorted((root / pkg).rglob("*.py")):
            h.update(str(f.relative_to(root)).encode())
            h.update(b"\0")
            h.update(f.read_bytes())
            h.update(b"\0")
    digest = h.hexdigest()[:16]
    if repo_root is None:
        _PKG_HASH = digest
    return digest


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def _npz_bytes(**arrays) -> bytes:
    import io
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    return buf.getvalue()


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, float) and not np.isfinite(v):
        return None if np.isnan(v) else (1e308 if v > 0 else -1e308)
    return v


class ResultsStore:
    """Append-only store of job rows with their images.

    Parameters
    ----------
    root : path
        Directory of the store (created on first write).
    """

    def __init__(self, root: Path | str = DEFAULT_ROOT):
        self.root = Path(root)
        self.rows_dir = self.root / "rows"
        self.images_dir = self.root / "images"
        self.refs_dir = self.root / "refs"
        self.stale_dir = self.root / "stale"

    # ----- Writing -----
    def write(self, row: dict, image: np.ndarray | None = None) -> Path:
        """Store one finished job: its image first, then its row (the commit point).

        ``row`` must contain ``key``; a row with the same key is replaced, so a job is stored once.
        """
        key = row["key"]
        if image is not None:
            img = np.asarray(image, dtype=np.float32)
            _atomic_write_bytes(self.images_dir / f"{key}.npz", _npz_bytes(image=img))
        row = _jsonable({**row, "api_version": API_VERSION, "has_image": image is not None})
        path = self.rows_dir / f"{key}.json"
        _atomic_write_bytes(path, json.dumps(row, sort_keys=True, indent=0).encode())
        return path

    def put_reference(self, ref_key: str, image: np.ndarray,
                      variance: np.ndarray | None = None, **meta) -> Path:
        """Store the reference image a job was scored against (once per ``ref_key``)."""
        path = self.refs_dir / f"{ref_key}.npz"
        if not path.exists():
            arrays = {"image": np.asarray(image, dtype=np.float32)}
            if variance is not None:
                arrays["variance"] = np.asarray(variance, dtype=np.float32)
            arrays["meta"] = np.array(json.dumps(_jsonable(meta)))
            _atomic_write_bytes(path, _npz_bytes(**arrays))
        return path

    def mark_stale(self, keys: Iterable[str]) -> int:
        """Move the rows with these keys to ``stale/`` (their images are deleted)."""
        n = 0
        for key in keys:
            src = self.rows_dir / f"{key}.json"
            if src.exists():
                self.stale_dir.mkdir(parents=True, exist_ok=True)
                os.replace(src, self.stale_dir / src.name)
                n += 1
            img = self.images_dir / f"{key}.npz"
            if img.exists():
                img.unlink()
        return n

    # ----- Reading -----
    def keys(self) -> set[str]:
        """Keys of every stored row."""
        if not self.rows_dir.is_dir():
            return set()
        return {p.stem for p in self.rows_dir.glob("*.json")}

    def get(self, key: str) -> dict | None:
        path = self.rows_dir / f"{key}.json"
        if not path.exists():
            return None
        return self._load_row(path)

    def _load_row(self, path: Path) -> dict:
        try:
            row = json.loads(path.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"results store row {str(path)!r} cannot be read: {e}") from None
        if row.get("api_version") != API_VERSION:
            raise ValueError(f"results store row {str(path)!r} has api_version "
                             f"{row.get('api_version')!r}; this harness reads {API_VERSION}")
        return row

    def rows(self) -> list[dict]:
        """Every stored row (order: by key)."""
        if not self.rows_dir.is_dir():
            return []
        return [self._load_row(p) for p in sorted(self.rows_dir.glob("*.json"))]

    def read(self, *, profile: str | None = None, status: str | None = None):
        """The consolidated table: a ``pandas.DataFrame`` with one row per stored job.

        Nested fields are flattened: ``metrics.smape`` becomes column ``smape``, ``phase_times.x``
        becomes ``phase_x`` and ``counters.y`` becomes ``counter_y``.
        """
        import pandas as pd
        flat = []
        for r in self.rows():
            f = {k: v for k, v in r.items() if not isinstance(v, dict)}
            f.update(r.get("metrics") or {})
            f.update({f"phase_{k}": v for k, v in (r.get("phase_times") or {}).items()})
            f.update({f"counter_{k}": v for k, v in (r.get("counters") or {}).items()})
            f["method_options"] = json.dumps(r.get("method_options") or {}, sort_keys=True)
            flat.append(f)
        df = pd.DataFrame(flat)
        if df.empty:
            return df
        if profile is not None:
            df = df[df["profile"] == profile]
        if status is not None:
            df = df[df["status"] == status]
        return df.reset_index(drop=True)

    def load_image(self, key: str) -> np.ndarray:
        with np.load(self.images_dir / f"{key}.npz") as z:
            return z["image"]

    def load_reference(self, ref_key: str) -> tuple[np.ndarray, np.ndarray | None]:
        with np.load(self.refs_dir / f"{ref_key}.npz") as z:
            return z["image"], (z["variance"] if "variance" in z.files else None)
