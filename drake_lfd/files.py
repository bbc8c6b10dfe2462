"""Files: the project's ``models/`` directory, and writing outputs so that nothing half-written is ever left
under the real name."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

from drake_lfd.errors import DrakeLfdError

#: the environment variable that points at another ``models/`` directory
MODELS_ENV_VAR = "DRAKE_LFD_MODELS"


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_atomic(path, data: str | bytes) -> Path:
    """Write ``data`` (text or bytes) to ``path``: to a temporary file in the same directory, then rename.

    The rename is atomic on one file system, so a reader sees the old file or
    the whole new one, and an interrupted run leaves no truncated output.
    Creates the parent directory.  Returns ``path`` as a :class:`~pathlib.Path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp makes the file private (0600); an output gets the permissions any new file gets.
        os.chmod(tmp, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            f.write(data.encode("utf-8") if isinstance(data, str) else data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def models_dir():
    """The directory that holds ``package.xml`` of ``drake_lfd_models``.

    The environment variable ``DRAKE_LFD_MODELS`` wins if set; otherwise the
    ``models/`` directory at the top of the source tree, next to the
    ``drake_lfd`` package (the package is installed editable).

    Returns
    -------
    pathlib.Path

    Raises
    ------
    DrakeLfdError
        If the directory or its ``package.xml`` is missing; the message names
        the path that was looked at and how it was chosen.
    """
    override = os.environ.get(MODELS_ENV_VAR)
    if override:
        path, origin = Path(override).expanduser(), f"${MODELS_ENV_VAR}"
    else:
        path = Path(__file__).resolve().parents[1] / "models"
        origin = "the source tree next to the drake_lfd package"
    manifest = path / "package.xml"
    if not manifest.is_file():
        raise DrakeLfdError(
            f"models directory {str(path)!r} (from {origin}) has no "
            f"package.xml; set {MODELS_ENV_VAR} to the drake_lfd models/ "
            "directory")
    return path
