"""Fixed-size telemetry: per-tick sums in a ring buffer, so a run of any length keeps the same memory.

A controller that runs for hours cannot keep one record per tick: at 30 Hz
that is over 100 000 records an hour.  A :class:`TickRing` keeps the last
``capacity`` ticks' sums in preallocated arrays (the slot of tick ``k`` is
``k % capacity``), which is all a summary over a cycle or a minute reads;
older ticks are overwritten.  Pure numpy: no pydrake.
"""

from __future__ import annotations

import numpy as np

from drake_lfd.errors import DrakeLfdError


class TickRing:
    """Sums of values per integer tick, for the most recent ``capacity`` ticks.

    ``add(tick, value)`` adds to that tick's sum; a tick older than the
    window (or than the slot's current tick) is dropped.  ``values(since,
    until)`` are the sums of the ticks held in ``[since, until]``, oldest
    first.  ``n_ticks`` counts every distinct tick ever added (not only the
    ones still held).

    Args:
        capacity: how many ticks are held (> 0).
    """

    def __init__(self, capacity: int):
        if not (isinstance(capacity, (int, np.integer)) and capacity > 0):
            raise DrakeLfdError(f"capacity: expected a whole number of ticks > 0, got {capacity!r}")
        self.capacity = int(capacity)
        self._tick = np.full(self.capacity, np.iinfo(np.int64).min, dtype=np.int64)
        # Written now (not lazily zeroed pages): the buffer's memory is resident from the start, so a
        # long run's memory does not creep up while the ring first fills.
        self._sum = np.full(self.capacity, 0.0)
        self._newest = np.iinfo(np.int64).min
        self.n_ticks = 0

    def add(self, tick: int, value: float) -> None:
        tick = int(tick)
        slot = tick % self.capacity
        held = self._tick[slot]
        if held == tick:
            self._sum[slot] += value
            return
        if tick < held or tick <= self._newest - self.capacity:
            return  # older than what the window holds
        self._tick[slot] = tick
        self._sum[slot] = value
        self.n_ticks += 1
        if tick > self._newest:
            self._newest = tick

    def clear(self) -> None:
        """Forget every tick (``n_ticks`` too)."""
        self._tick[:] = np.iinfo(np.int64).min
        self._sum[:] = 0.0
        self._newest = np.iinfo(np.int64).min
        self.n_ticks = 0

    def _held(self, since=None, until=None) -> np.ndarray:
        ok = self._tick > self._newest - self.capacity
        if since is not None:
            ok &= self._tick >= since
        if until is not None:
            ok &= self._tick <= until
        return np.flatnonzero(ok)

    def values(self, since: int | None = None, until: int | None = None) -> np.ndarray:
        """The sums of the held ticks in ``[since, until]`` (either open if None), oldest first."""
        idx = self._held(since, until)
        return self._sum[idx[np.argsort(self._tick[idx], kind="stable")]]

    def items(self, since: int | None = None, until: int | None = None) -> dict:
        """``{tick: sum}`` of the held ticks in ``[since, until]``, oldest first."""
        idx = self._held(since, until)
        idx = idx[np.argsort(self._tick[idx], kind="stable")]
        return dict(zip(self._tick[idx].tolist(), self._sum[idx].tolist()))

    def __len__(self) -> int:
        return int(self._held().size)

    @property
    def nbytes(self) -> int:
        """The memory the buffer holds, bytes (fixed at construction)."""
        return int(self._tick.nbytes + self._sum.nbytes)
