"""Learned models on disk: one versioned ``.npz`` of plain arrays (no pickle).

A model file holds numeric and string arrays only, under flat names
(``leader/gmp/x`` ...), plus three header entries:

* ``format`` -- :data:`FORMAT_NAME`, so a stray ``.npz`` is recognised as not ours;
* ``format_version`` -- :data:`FORMAT_VERSION`, raised whenever the set or the
  meaning of the arrays changes; a file of another version is refused, never
  reinterpreted;
* ``kind`` -- the class that wrote it (``"GaussianMovementPrimitive"``,
  ``"PosePrimitive"``, ``"DualArmSkill"``); loading it as another class is refused.

Files are read with ``allow_pickle=False`` and written atomically (a temporary
file in the same directory, then :func:`os.replace`), so a reader never sees a
half-written model and a crash mid-write leaves the old file in place.
"""

from __future__ import annotations

import os
import tempfile
import zipfile
from pathlib import Path

import numpy as np

from drake_lfd.errors import DrakeLfdError

FORMAT_NAME = "drake-lfd-model"
#: bump when the arrays a model file holds, or their meaning, change
FORMAT_VERSION = 2


class ModelFileError(DrakeLfdError):
    """A model file that cannot be used: missing, corrupt, of another format version or of another kind."""


def write_model(path, kind: str, arrays: dict, metadata: dict | None = None) -> Path:
    """Write ``arrays`` (name -> ndarray) as a model file of ``kind`` at ``path``, atomically.

    ``metadata`` (name -> str) is stored beside the model (see :func:`read_metadata`);
    loading the model ignores it.  Returns the path written.  Object arrays
    are refused (they would need pickle).
    """
    path = Path(path)
    payload = {"format": np.array(FORMAT_NAME), "format_version": np.array(FORMAT_VERSION), "kind": np.array(kind)}
    for name, value in (metadata or {}).items():
        payload[f"meta/{name}"] = np.array(str(value))
    for name, value in arrays.items():
        arr = np.asarray(value)
        if arr.dtype == object:
            raise DrakeLfdError(f"{name}: cannot store an object array in a model file (no pickle)")
        payload[name] = arr
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, **payload)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def read_model(path, kind: str) -> dict:
    """All arrays of the model file at ``path``, checked to be of ``kind`` and of :data:`FORMAT_VERSION`.

    Raises
    ------
    ModelFileError
        The file is missing, not a readable ``.npz``, not a drake-lfd model,
        of another format version, or of another kind.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file (expected a {kind} saved by drake-lfd)")
    try:
        with np.load(path, allow_pickle=False) as npz:
            arrays = {name: npz[name] for name in npz.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, KeyError) as e:
        raise ModelFileError(f"{path}: not a readable model file ({type(e).__name__}: {e}); expected a {kind} "
                             f"written by drake-lfd (.npz, format version {FORMAT_VERSION})") from e
    if str(arrays.get("format", "")) != FORMAT_NAME:
        raise ModelFileError(f"{path}: not a drake-lfd model file (no '{FORMAT_NAME}' header); expected a {kind}")
    version = arrays.get("format_version")
    if version is None or version.shape != () or int(version) != FORMAT_VERSION:
        raise ModelFileError(f"{path}: model file format version {None if version is None else version.tolist()}, "
                             f"this drake-lfd reads version {FORMAT_VERSION}; refit and save it again")
    found = str(arrays.get("kind", ""))
    if found != kind:
        raise ModelFileError(f"{path}: holds a {found or 'model of unknown kind'}, expected a {kind}")
    return arrays


def read_metadata(path, kind: str) -> dict:
    """The ``metadata`` strings stored with a model file (checked as :func:`read_model` does)."""
    return {k: str(v) for k, v in sub(read_model(path, kind), "meta").items()}


def take(arrays: dict, path, name: str, shape=None) -> np.ndarray:
    """``arrays[name]``, or a :class:`ModelFileError` naming the file and the missing/ill-shaped entry."""
    if name not in arrays:
        raise ModelFileError(f"{path}: model file lacks the array {name!r}; the file is incomplete or corrupt")
    a = arrays[name]
    if shape is not None and (a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape))):
        raise ModelFileError(f"{path}: array {name!r} has shape {a.shape}, expected {shape}")
    return a


def sub(arrays: dict, prefix: str) -> dict:
    """The entries under ``prefix/``, with the prefix removed."""
    p = prefix + "/"
    return {k[len(p):]: v for k, v in arrays.items() if k.startswith(p)}


def prefixed(prefix: str, arrays: dict) -> dict:
    """``arrays`` with every name put under ``prefix/``."""
    return {f"{prefix}/{k}": v for k, v in arrays.items()}
