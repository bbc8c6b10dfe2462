"""Fit a skill once, then load it: a cache keyed by what the fit depends on.

:func:`fit_or_load` returns a cached skill when one was fitted on the *same
bytes* of the same demonstration files with the *same* fit settings by a
drake-lfd of the same version, search defaults and model-file format;
otherwise it fits, saves and says why.  A cached file that is corrupt, of another format version or of
other demonstrations is never used: it is refitted with a message, never
silently trusted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from drake_lfd import __version__
from drake_lfd.abc_smc import ABCSettings
from drake_lfd.errors import DrakeLfdError
from drake_lfd.model_file import FORMAT_VERSION, ModelFileError, read_metadata
from drake_lfd.skill import DualArmSkill


def cache_key(demo_files: Sequence, fit_settings: dict) -> str:
    """SHA-256 (hex) of the model-file format version, each demonstration file's bytes, and the fit settings.

    The files are hashed in the order given (a leader/follower swap is another
    skill); ``fit_settings`` must be JSON-serializable (numbers, strings,
    lists, dicts) and is hashed with sorted keys.
    """
    if len(demo_files) == 0:
        raise DrakeLfdError("demo_files: expected at least one demonstration file")
    h = hashlib.sha256()
    h.update(f"drake-lfd model format {FORMAT_VERSION}\n".encode())
    for f in demo_files:
        path = Path(f)
        if not path.is_file():
            raise DrakeLfdError(f"demo_files: {path} is not a file")
        data = path.read_bytes()
        h.update(f"file {len(data)}\n".encode())
        h.update(data)
    try:
        settings = json.dumps(fit_settings, sort_keys=True, default=_json_default)
    except TypeError as e:
        raise DrakeLfdError(f"fit_settings: must be JSON-serializable (numbers, strings, lists, dicts): {e}") from e
    h.update(f"settings {settings}\n".encode())
    return h.hexdigest()


def _json_default(value):
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"{type(value).__name__} is not JSON-serializable")


def cache_path(cache_dir, key: str) -> Path:
    """Where the skill of ``key`` is cached: ``cache_dir/dual_arm_skill-<first 16 hex digits>.npz``."""
    return Path(cache_dir) / f"dual_arm_skill-{key[:16]}.npz"


def fit_or_load(cache_dir, demo_files: Sequence, fit_settings: dict, fit_fn: Callable[[], DualArmSkill], *,
                refit: bool = False) -> tuple[DualArmSkill, bool, str]:
    """The skill for these demonstrations and settings: loaded from ``cache_dir`` if cached, else fitted and saved.

    Parameters
    ----------
    cache_dir : path
        Directory of cached skills (created if missing).
    demo_files : sequence of paths
        Every file the fit reads (e.g. the two arms' CSVs and the demo's YAML).
    fit_settings : dict
        Everything else the fit depends on (seed, kernel, fit mode, ...), JSON-serializable.
    fit_fn : callable () -> DualArmSkill
        Fits the skill; called only when no usable cached skill exists (or ``refit``).
    refit : bool
        Fit even if a cached skill exists (and overwrite it).

    Returns
    -------
    skill : DualArmSkill
    loaded : bool
        True if the skill came from the cache.
    reason : str
        One line for the user, e.g. ``"loaded cached skill <path>"`` or
        ``"fitted (no cached skill for these demonstrations and settings); saved <path>"``.

    Example
    -------
    >>> skill, loaded, reason = fit_or_load("~/.cache/drake_lfd", [left_csv, right_csv, meta_yaml],
    ...                                     {"seed": 0}, lambda: DualArmSkill.fit(left, right, keys, seed=0))
    >>> print(reason)
    """
    # The library's own search defaults are part of what a fit depends on: a release that changes
    # them must not load skills searched with the old ones.
    key = cache_key(demo_files, {"settings": fit_settings, "drake_lfd": __version__,
                                 "abc_defaults": dataclasses.asdict(ABCSettings())})
    path = cache_path(Path(cache_dir).expanduser(), key)
    if refit:
        why = "--refit asked for a new fit"
    elif not path.exists():
        why = "no cached skill for these demonstrations and settings"
    else:
        try:
            stored = read_metadata(path, "DualArmSkill").get("cache_key")
            if stored != key:
                why = f"cached {path} was fitted on other demonstrations or settings"
            else:
                return DualArmSkill.load(path), True, f"loaded cached skill {path}"
        except ModelFileError as e:
            why = f"cached skill unusable: {e}"
    skill = fit_fn()
    if not isinstance(skill, DualArmSkill):
        raise DrakeLfdError(f"fit_fn: expected it to return a DualArmSkill, got {type(skill).__name__}")
    try:
        skill.save(path, metadata={"cache_key": key})
        saved = f"saved {path}"
    except OSError as e:
        saved = f"could not write the cache {path}: {e}"
    return skill, False, f"fitted ({why}); {saved}"
