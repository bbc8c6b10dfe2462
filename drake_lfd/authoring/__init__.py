"""Writers of the model files in ``models/`` (the ADAM URDF, the rack's SDF, the example goal streams).

Each module's ``main`` is what the matching script in ``models/`` runs; ``--check`` tells whether the
committed file is stale. They depend on numpy only (the demonstrations' recorder, which needs the IK, is
:mod:`drake_lfd.systems.demo_recording`).
"""

from pathlib import Path

from drake_lfd.files import write_atomic


def write_or_check(path, text: str, check: bool, script: str) -> int:
    """Write ``text`` to ``path`` (atomically), or with ``check`` compare it: 1 if the file is stale, naming the
    ``script`` that rewrites it; 0 otherwise (the exit status of a writer's ``main``)."""
    path = Path(path)
    if check:
        if (path.read_text() if path.exists() else "") != text:
            print(f"{path} is stale: rerun {script}")
            return 1
        return 0
    write_atomic(path, text)
    return 0
