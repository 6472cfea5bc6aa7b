"""The results store: one row per finished job, appended atomically; images in a gitignored cache.

Layout under ``root`` (default ``cache/store``)::

    rows/<key>.json          one finished job (succeeded or failed), written to a temp name and
                             ``os.replace``d, so a killed sweep never leaves a partial row
    images/<key>.npz         the job's image (float32, (H, W, 3)), written before its row
    refs/<ref_key>.npz       the reference image (and its variance) the job was scored against
    stale/<key>.json         rows invalidated by a newer scene / method / package version
    damaged/<name>           rows (and their images) that failed their checksum, moved aside by
                             the sweep, which then reruns their jobs

Every row carries a ``checksum`` (SHA-256 of its other fields) and, when it has an image, the
SHA-256 of the image file (``image_sha256``); a reference's npz carries the SHA-256 of its arrays
in its metadata. What fails its check is never trusted: :meth:`ResultsStore.rows` leaves a damaged
row out (as if missing, so the sweep reruns its job) and lists it in :meth:`ResultsStore.damaged`;
a damaged reference reads as missing and is rendered again.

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

__all__ = ["ResultsStore", "StoreDamageError", "API_VERSION", "stable_hash",
           "package_source_hash", "IDENTITY"]

API_VERSION = 1
DEFAULT_ROOT = Path("cache/store")
IDENTITY = ("profile", "scene", "method", "budget_kind", "budget_value", "seed_index")
_PACKAGES = ("transport", "estimators", "baselines")


class StoreDamageError(ValueError):
    """A store entry (row, image, reference) is missing, truncated or fails its checksum."""


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _row_checksum(row: dict) -> str:
    """SHA-256 of a (JSON-ready) row without its own ``checksum`` field."""
    return stable_hash({k: v for k, v in row.items() if k != "checksum"}, n=64)


def _arrays_checksum(arrays: dict) -> str:
    """SHA-256 over the names, dtypes, shapes and bytes of a reference's arrays."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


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
        self.damaged_dir = self.root / "damaged"
        self._image_ok: dict = {}  # image path -> (size, mtime_ns, sha256) already verified

    # ----- Writing -----
    def write(self, row: dict, image: np.ndarray | None = None) -> Path:
        """Store one finished job: its image first, then its row (the commit point).

        ``row`` must contain ``key``; a row with the same key is replaced, so a job is stored once.
        """
        key = row["key"]
        row = {k: v for k, v in row.items() if k not in ("checksum", "image_sha256")}
        if image is not None:
            data = _npz_bytes(image=np.asarray(image, dtype=np.float32))
            _atomic_write_bytes(self.images_dir / f"{key}.npz", data)
            row["image_sha256"] = _sha256(data)
        row = _jsonable({**row, "api_version": API_VERSION, "has_image": image is not None})
        row["checksum"] = _row_checksum(row)
        path = self.rows_dir / f"{key}.json"
        _atomic_write_bytes(path, json.dumps(row, sort_keys=True, indent=0).encode())
        return path

    def put_reference(self, ref_key: str, image: np.ndarray,
                      variance: np.ndarray | None = None, **meta) -> Path:
        """Store the reference image a job was scored against (once per ``ref_key``)."""
        path = self.refs_dir / f"{ref_key}.npz"
        if self.reference_problem(ref_key) is not None:
            arrays = {"image": np.asarray(image, dtype=np.float32)}
            if variance is not None:
                arrays["variance"] = np.asarray(variance, dtype=np.float32)
            meta = {**meta, "arrays_sha256": _arrays_checksum(arrays)}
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

    def quarantine_damaged(self) -> list[tuple[Path, str]]:
        """Move every damaged row (and its image) to ``damaged/``; returns ``(path, reason)``
        per row moved. Their jobs then count as missing and the next sweep renders them again."""
        moved = self.damaged()
        for path, _ in moved:
            self.damaged_dir.mkdir(parents=True, exist_ok=True)
            os.replace(path, self.damaged_dir / path.name)
            img = self.images_dir / f"{path.stem}.npz"
            if img.exists():
                os.replace(img, self.damaged_dir / img.name)
        return moved

    # ----- Reading -----
    def keys(self) -> set[str]:
        """Keys of every stored row that passes its checks."""
        return {r["key"] for r in self.rows()}

    def get(self, key: str) -> dict | None:
        """The row of ``key``, or None when it is missing or damaged."""
        path = self.rows_dir / f"{key}.json"
        if not path.exists():
            return None
        row, problem = self._load_row(path)
        return row if problem is None else None

    def _load_row(self, path: Path) -> tuple[dict | None, str | None]:
        """``(row, None)`` for a sound row, ``(None, reason)`` for a damaged one.

        An intact row of another format version is not damage but another harness: ``ValueError``.
        """
        try:
            row = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
            return None, f"cannot be read: {e}"
        if not isinstance(row, dict):
            return None, "is not a JSON object"
        sound = "checksum" in row and row["checksum"] == _row_checksum(row)
        if row.get("api_version") != API_VERSION and (sound or "checksum" not in row):
            # Intact, but written by another harness version (older ones had no checksum).
            raise ValueError(f"results store row {str(path)!r} has api_version "
                             f"{row.get('api_version')!r}; this harness reads {API_VERSION}")
        if "checksum" not in row:
            return None, "has no checksum"
        if not sound:
            return None, "fails its checksum (edited or damaged)"
        if row.get("key") != path.stem:
            return None, f"has key {row.get('key')!r}, not its file name's"
        if row.get("has_image"):
            problem = self._image_problem(row)
            if problem is not None:
                return None, problem
        return row, None

    def _image_problem(self, row: dict) -> str | None:
        path = self.images_dir / f"{row['key']}.npz"
        try:
            st = path.stat()
        except OSError:
            return "its image is missing"
        cached = self._image_ok.get(path)
        if cached is not None and cached[:2] == (st.st_size, st.st_mtime_ns):
            digest = cached[2]
        else:
            digest = _sha256(path.read_bytes())
            self._image_ok[path] = (st.st_size, st.st_mtime_ns, digest)
        if digest != row.get("image_sha256"):
            return "its image fails its checksum (truncated or damaged)"
        return None

    def _scan(self) -> tuple[list[dict], list[tuple[Path, str]]]:
        if not self.rows_dir.is_dir():
            return [], []
        good, bad = [], []
        for p in sorted(self.rows_dir.glob("*.json")):
            row, problem = self._load_row(p)
            if problem is None:
                good.append(row)
            else:
                bad.append((p, problem))
        return good, bad

    def rows(self) -> list[dict]:
        """Every stored row that passes its checks (order: by key); see :meth:`damaged`."""
        return self._scan()[0]

    def damaged(self) -> list[tuple[Path, str]]:
        """``(path, reason)`` of every row left out by :meth:`rows` because it fails a check."""
        return self._scan()[1]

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
        """The image of a sound row; :class:`StoreDamageError` if the row or image is damaged."""
        row = self.get(key)
        if row is None or not row.get("has_image"):
            raise StoreDamageError(f"results store image of row {key!r} is missing or damaged")
        try:
            with np.load(self.images_dir / f"{key}.npz") as z:
                return z["image"]
        except Exception as e:  # noqa: BLE001 - changed since the check: still damage
            raise StoreDamageError(f"results store image {key!r} cannot be read: "
                                   f"{type(e).__name__}: {e}") from None

    def _read_reference(self, ref_key: str):
        path = self.refs_dir / f"{ref_key}.npz"
        if not path.exists():
            raise StoreDamageError(f"reference {ref_key!r} is not in the store")
        try:
            with np.load(path) as z:
                arrays = {n: z[n] for n in z.files}
            meta = json.loads(str(arrays.pop("meta"))) if "meta" in arrays else {}
        except Exception as e:  # noqa: BLE001 - truncated zip, bad CRC, bad JSON ...
            raise StoreDamageError(f"reference {str(path)!r} cannot be read: "
                                   f"{type(e).__name__}: {e}") from None
        if "image" not in arrays:
            raise StoreDamageError(f"reference {str(path)!r} has no image")
        want = meta.get("arrays_sha256")
        # Older entries carry no checksum; the zip's per-member CRC-32 (checked on reading) is
        # then the only check.
        if want is not None and want != _arrays_checksum(arrays):
            raise StoreDamageError(f"reference {str(path)!r} fails its checksum")
        return arrays["image"], arrays.get("variance"), meta

    def reference_problem(self, ref_key: str) -> str | None:
        """None if the reference is stored and sound, else why not ("missing", damaged ...)."""
        if not (self.refs_dir / f"{ref_key}.npz").exists():
            return "missing"
        try:
            self._read_reference(ref_key)
        except StoreDamageError as e:
            return str(e)
        return None

    def load_reference(self, ref_key: str) -> tuple[np.ndarray, np.ndarray | None]:
        """``(image, variance or None)``; :class:`StoreDamageError` if missing or damaged."""
        image, variance, _ = self._read_reference(ref_key)
        return image, variance
