"""Long fits kept on disk, so that a notebook run a second time takes minutes, not the whole fit again.

:func:`cached` runs a computation once per key and keeps its result in the cache folder
(``$DHSP_CACHE``, else ``~/.cache/dhsp-lite``; ``DHSP_CACHE=off`` turns caching off). The key is
everything the result depends on that the caller names (settings, seed, the input arrays, hashed)
plus a fingerprint of the installed ``dhsp_lite`` source, so a changed library never returns an
old result. Results are pickled and written atomically; a file that cannot be read is computed
again. Only this library's own files are ever read back: point ``DHSP_CACHE`` at a folder you own.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import pickle
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from dhsp_lite.io import atomic_path

__all__ = ["cache_dir", "cached", "source_fingerprint", "source_fingerprint_now"]

T = TypeVar("T")
_OFF = {"off", "0", "no", "false", "none"}


def cache_dir() -> Path | None:
    """The cache folder, or None when ``DHSP_CACHE`` turns caching off."""
    value = os.environ.get("DHSP_CACHE")
    if value is not None and value.strip().lower() in _OFF:
        return None
    return Path(value).expanduser() if value else Path.home() / ".cache" / "dhsp-lite"


@functools.lru_cache(maxsize=1)
def source_fingerprint() -> str:
    """A hash of every ``.py`` file of the installed ``dhsp_lite`` package (names and contents), computed
    once per process (:func:`source_fingerprint_now` reads the files again)."""
    return source_fingerprint_now()


def source_fingerprint_now() -> str:
    """:func:`source_fingerprint` of the files as they are on disk at this moment (not cached): how a
    long benchmark notices that the package's source was edited while it ran."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:16]


def _canonical(value: Any) -> Any:
    """A JSON-able stand-in for a key value: arrays by shape, dtype and content hash."""
    if isinstance(value, np.ndarray):
        data = np.ascontiguousarray(value)
        return {"array": list(data.shape), "dtype": str(data.dtype), "sha256": hashlib.sha256(data.tobytes()).hexdigest()}
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {"dataclass": type(value).__name__, **{k: _canonical(v) for k, v in dataclasses.asdict(value).items()}}
    if isinstance(value, dict):
        return {str(k): _canonical(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_canonical(v) for v in value]
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    raise ValueError(f"cannot use a {type(value).__name__} in a cache key: pass arrays, dataclasses or plain values")


def cached(name: str, key: dict[str, Any], compute: Callable[[], T]) -> T:
    """``compute()``, or its result from an earlier call with the same ``name`` and ``key``.

    Args:
        name: what is computed (part of the file name), e.g. ``"prior3d"``.
        key: everything the result depends on: settings (dataclasses or plain values), seeds and
            input arrays (hashed by content).
        compute: the computation; its result must pickle.

    Returns:
        The result.

    Raises:
        ValueError: a key value that cannot be hashed (neither array, dataclass nor plain value).
    """
    folder = cache_dir()
    text = json.dumps({"name": name, "source": source_fingerprint(), "key": _canonical(key)}, sort_keys=True)
    if folder is None:
        return compute()
    path = folder / f"{name}-{hashlib.sha256(text.encode()).hexdigest()[:24]}.pkl"
    if path.exists():
        try:
            with open(path, "rb") as fh:
                stored_key, value = pickle.load(fh)
            if stored_key == text:
                return value
        except (OSError, EOFError, pickle.UnpicklingError, ValueError, AttributeError, ImportError):
            pass  # unreadable or from another version: compute again
    value = compute()
    try:
        with atomic_path(path) as tmp, open(tmp, "wb") as fh:
            pickle.dump((text, value), fh, protocol=pickle.HIGHEST_PROTOCOL)
    except OSError:  # a read-only or full disk only costs the next run its time
        pass
    return value
