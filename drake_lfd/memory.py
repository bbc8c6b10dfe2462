"""The process's memory, split so a growth can be told apart: anonymous, file-backed, C heap in use.

A soak asks whether memory stays flat.  Resident memory (RSS) alone cannot
say why it grew: on Linux it is the sum of

- **anonymous** pages (``RssAnon``): the heaps, numpy's buffers, Drake's
  objects -- where a leak would show;
- **file-backed** pages (``RssFile``): shared libraries' code and data read
  from disk the first time they are used (a simulation's first step pages in
  the code it runs).  They are bounded by the libraries' size and
  the kernel may drop them again at any time; they are not allocations.

The C heap's own figure (``heap_in_use``, glibc's ``mallinfo2``) is what
the program holds; the heap's free part is memory freed but kept by the
allocator for reuse.  That part can grow with no leak at all: glibc serves an
allocation of at least its *mmap threshold* with a mapping of its own, given
back when freed, and a smaller one from the heap -- and it raises that
threshold to the size of every mapped block freed (up to 32 MiB).  After a
fit has freed arrays of tens of MB, a cycle's transient arrays of a few
hundred kB (a re-plan, a summary) come from the heap, extend it when no free
piece is large enough, and leave it that much larger when freed.
:func:`bound_heap_growth` fixes the thresholds, so such arrays are mapped and
returned again.

Every figure is ``None`` where the platform does not provide it (not
Linux, not glibc).  No pydrake.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
from dataclasses import asdict, dataclass

from drake_lfd.errors import DrakeLfdError

_MB = float(2**20)


class _Mallinfo2(ctypes.Structure):
    # glibc >= 2.33, <malloc.h>: every field a size_t.
    _fields_ = [(name, ctypes.c_size_t) for name in
                ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks", "uordblks", "fordblks",
                 "keepcost")]


def _libc():
    name = ctypes.util.find_library("c")
    try:
        return ctypes.CDLL(name) if name else None
    except OSError:
        return None


_LIBC = _libc()
_MALLINFO2 = getattr(_LIBC, "mallinfo2", None)
if _MALLINFO2 is not None:
    _MALLINFO2.restype = _Mallinfo2
    _MALLINFO2.argtypes = []
_MALLOPT = getattr(_LIBC, "mallopt", None)
if _MALLOPT is not None:
    _MALLOPT.restype = ctypes.c_int
    _MALLOPT.argtypes = [ctypes.c_int, ctypes.c_int]
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3  # <malloc.h>
#: what :func:`bound_heap_growth` sets: blocks from this size on are mapped on their own (glibc starts at 128 KiB)
MMAP_THRESHOLD = 256 * 1024
#: ... and free space above this at the heap's top is given back at once
TRIM_THRESHOLD = 1024 * 1024


@dataclass(frozen=True)
class Memory:
    """One reading, MB: ``rss`` (resident), ``rss_anon`` and ``rss_file`` (its anonymous and file-backed
    parts), ``heap_in_use`` and ``heap_free`` (the C heap's allocated and freed-but-kept bytes),
    ``heap_mapped`` (the part of ``heap_in_use`` in blocks mapped on their own)."""

    rss: float
    rss_anon: float | None
    rss_file: float | None
    heap_in_use: float | None
    heap_free: float | None
    heap_mapped: float | None

    def as_dict(self, prefix: str = "", suffix: str = "") -> dict:
        """``{prefix + name + suffix: value rounded to 0.01 MB}``: ``as_dict(suffix="_mb_start")`` has
        ``rss_anon_mb_start``."""
        return {f"{prefix}{k}{suffix}": (None if v is None else round(v, 2)) for k, v in asdict(self).items()}


def _status_mb() -> dict:
    out = {}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key in ("VmRSS", "RssAnon", "RssFile"):
                    out[key] = int(value.split()[0]) / 1024.0  # kB
    except (OSError, ValueError, IndexError):
        return {}
    return out


def rss_mb() -> float:
    """The process's resident memory now, MB (Linux ``/proc``; elsewhere the peak from ``getrusage``)."""
    try:
        with open("/proc/self/statm") as f:
            return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / _MB
    except (OSError, ValueError, IndexError):
        import resource

        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def memory() -> Memory:
    """The process's memory now (see the module docstring); ``None`` for a figure the platform lacks."""
    status = _status_mb()
    in_use = free = mapped = None
    if _MALLINFO2 is not None:
        m = _MALLINFO2()
        in_use, free, mapped = (m.uordblks + m.hblkhd) / _MB, m.fordblks / _MB, m.hblkhd / _MB
    return Memory(status.get("VmRSS", rss_mb()), status.get("RssAnon"), status.get("RssFile"), in_use, free, mapped)


def bound_heap_growth(mmap_threshold: int = MMAP_THRESHOLD, trim_threshold: int = TRIM_THRESHOLD) -> bool:
    """Fix the C allocator's thresholds for the rest of the process (glibc ``mallopt``); False where
    there is no glibc.

    From now on a block of ``mmap_threshold`` bytes or more is mapped on its
    own and unmapped when freed, and free space at the heap's top beyond
    ``trim_threshold`` is given back, instead of both thresholds following
    the largest block freed so far (see the module docstring).  The heap then
    holds what is in use plus bounded slack, however long the run.  The cost
    is a map and an unmap per large block not served from free heap space:
    a handful per cycle of the task, far fewer than its ticks (measured in
    ``docs/cycles.md``).
    """
    for name, value in (("mmap_threshold", mmap_threshold), ("trim_threshold", trim_threshold)):
        if not isinstance(value, int) or isinstance(value, bool) or not 0 < value <= 2**30:
            raise DrakeLfdError(f"{name}: expected a whole number of bytes in (0, 2**30], got {value!r}")
    if _MALLOPT is None:
        return False
    return bool(_MALLOPT(_M_MMAP_THRESHOLD, mmap_threshold)) and bool(_MALLOPT(_M_TRIM_THRESHOLD, trim_threshold))


__all__ = ["MMAP_THRESHOLD", "TRIM_THRESHOLD", "Memory", "bound_heap_growth", "memory", "rss_mb"]
