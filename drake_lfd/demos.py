"""Demonstrations: loading, validation and resampling.

The on-disk format (DESIGN.md) is a CSV with a header and one row per sample,
``x,y,z,qx,qy,qz,qw,time`` (metres, unit quaternion x,y,z,w, seconds), as
ADAM's kinesthetic recordings write it.  Extra columns are kept; a ``phase``
column holds labels.  A dual-arm demonstration is two such files or one file
whose columns carry ``left_`` / ``right_`` prefixes.  ``.npz`` files hold the
same columns as arrays (``time`` plus either the named columns or a
``values`` array).
"""

from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from drake_lfd.errors import DrakeLfdError
from drake_lfd.se3 import as_unit_quaternions, hemisphere_continuous

POSE_COLUMNS = ("x", "y", "z", "qx", "qy", "qz", "qw")


@dataclass
class Demo:
    """One demonstration: sample times and values, with optional phase labels.

    Attributes
    ----------
    t : ndarray, shape (N,)
        Strictly increasing sample times (s).
    values : ndarray, shape (N, M)
        Samples; for poses the columns are ``x, y, z, qx, qy, qz, qw``.
    columns : tuple of str
        Name of each column of ``values``.
    phases : ndarray of str, shape (N,), or None
        Phase label per sample, when the recording has them.
    """

    t: np.ndarray
    values: np.ndarray
    columns: tuple = field(default_factory=tuple)
    phases: np.ndarray | None = None

    def __post_init__(self):
        self.t, self.values = validate_demo(self.t, self.values, name="demo")
        if not self.columns:
            self.columns = tuple(f"q{i}" for i in range(self.values.shape[1]))
        if len(self.columns) != self.values.shape[1]:
            raise DrakeLfdError(f"columns: {len(self.columns)} names for {self.values.shape[1]} value columns")

    @property
    def is_pose(self) -> bool:
        return tuple(self.columns) == POSE_COLUMNS

    def phase_span(self, label: str) -> tuple[float, float]:
        """First and last time stamped with phase ``label``."""
        if self.phases is None:
            raise DrakeLfdError("phase: this demonstration has no phase labels")
        idx = np.flatnonzero(self.phases == label)
        if idx.size == 0:
            raise DrakeLfdError(f"phase: no sample labelled {label!r}; labels are {sorted(set(self.phases))}")
        return float(self.t[idx[0]]), float(self.t[idx[-1]])


#: the largest magnitude a demonstration's value or time may have: beyond it a fit squares numbers past float range
MAX_ABS_VALUE = 1e6


def validate_times(t, name: str = "t") -> np.ndarray:
    """Return ``t`` as a float array (N,), N >= 2, finite, strictly increasing."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1:
        raise DrakeLfdError(f"{name}: expected a 1-D array of times, got shape {t.shape}")
    if t.size < 2:
        raise DrakeLfdError(f"{name}: need at least 2 samples, got {t.size}")
    if not np.all(np.isfinite(t)):
        raise DrakeLfdError(f"{name}: contains NaN or inf")
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.argmax(dt <= 0))
        what = "duplicate" if dt[k] == 0 else "decreasing"
        raise DrakeLfdError(
            f"{name}: time stamps must be strictly increasing; {what} stamp at index {k + 1} "
            f"({t[k]:.6g} -> {t[k + 1]:.6g})"
        )
    return t


def validate_demo(t, values, name: str = "demo") -> tuple[np.ndarray, np.ndarray]:
    """Validate one demonstration; returns (t (N,), values (N, M))."""
    t = validate_times(t, f"{name} times")
    values = np.asarray(values, dtype=float)
    if values.ndim == 1:
        values = values[:, None]
    if values.ndim != 2:
        raise DrakeLfdError(f"{name}: expected an array of shape (N, M), got shape {values.shape}")
    if values.shape[0] != t.size:
        raise DrakeLfdError(f"{name}: {values.shape[0]} samples but {t.size} time stamps")
    bad = ~np.isfinite(values)
    if bad.any():
        r, c = np.argwhere(bad)[0]
        raise DrakeLfdError(f"{name}: NaN or inf at sample {r}, column {c}")
    big = np.abs(values) > MAX_ABS_VALUE
    if big.any():
        r, c = np.argwhere(big)[0]
        raise DrakeLfdError(f"{name}: got {values[r, c]:.6g} at sample {r}, column {c}, expected a magnitude "
                            f"<= {MAX_ABS_VALUE:g} (the kernel's squared distances would overflow)")
    if np.abs(t).max() > MAX_ABS_VALUE:
        raise DrakeLfdError(f"{name} times: got {np.abs(t).max():.6g} s, expected times within "
                            f"+-{MAX_ABS_VALUE:g} s")
    return t, values


def _read_csv(path: Path):
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.reader(f))
    except OSError as e:
        raise DrakeLfdError(f"path: cannot read demonstration {str(path)!r}: {e.strerror}") from e
    except (UnicodeDecodeError, csv.Error) as e:
        raise DrakeLfdError(f"path: {str(path)!r} is not a CSV text file (a binary file?): {e}") from None
    if len(rows) < 2:
        raise DrakeLfdError(f"path: {str(path)!r} has no data rows (expected a header and samples)")
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    for i, r in enumerate(body):
        if len(r) != len(header):
            raise DrakeLfdError(f"path: {str(path)!r} line {i + 2} has {len(r)} fields, header has {len(header)}")
    cols = {}
    for j, h in enumerate(header):
        raw = [r[j].strip() for r in body]
        numeric = [_number(v) for v in raw]
        bad = [i for i, v in enumerate(numeric) if v is None]
        if not bad:
            cols[h] = np.array(numeric)
        elif len(bad) == len(raw) or h.endswith("phase"):
            cols[h] = np.array(raw)  # a text column (phase labels)
        else:
            # A numeric column with a cell that is not a number: a typo or a corrupted file.
            raise DrakeLfdError(f"path: {str(path)!r} line {bad[0] + 2}, column {h!r}: got {raw[bad[0]]!r}, "
                                "expected a number")
    return cols


def _number(text: str):
    try:
        return float(text)
    except ValueError:
        return None


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as e:
        raise DrakeLfdError(f"path: cannot read demonstration {str(path)!r}: {e}") from e


def _columns_from(path: Path):
    if not path.exists():
        raise DrakeLfdError(f"path: demonstration file {str(path)!r} does not exist")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        return _read_csv(path)
    if suffix == ".npz":
        return _read_npz(path)
    raise DrakeLfdError(f"path: unsupported demonstration format {suffix!r} for {str(path)!r}; expected .csv or .npz")


def _demo_from_columns(cols: dict, prefix: str, source: str) -> Demo:
    tkey = next((k for k in (f"{prefix}time", "time", "t") if k in cols), None)
    if tkey is None:
        raise DrakeLfdError(f"path: {source} has no 'time' column")
    names = [f"{prefix}{c}" for c in POSE_COLUMNS]
    if all(n in cols for n in names):
        values = np.stack([np.asarray(cols[n], dtype=float) for n in names], axis=1)
        columns = POSE_COLUMNS
    elif "values" in cols:
        values = np.asarray(cols["values"], dtype=float)
        columns = tuple(str(c) for c in cols.get("columns", [])) or ()
    else:
        missing = [n for n in names if n not in cols]
        raise DrakeLfdError(f"path: {source} lacks columns {missing} (expected {','.join(POSE_COLUMNS)},time)")
    phases = None
    for pk in (f"{prefix}phase", "phase"):
        if pk in cols:
            phases = np.asarray(cols[pk]).astype(str)
            break
    t = np.asarray(cols[tkey], dtype=float)
    try:
        demo = Demo(t, values, columns, phases)
    except DrakeLfdError as e:
        raise DrakeLfdError(f"path: {source}: {e}") from None
    if demo.is_pose:
        q = as_unit_quaternions(demo.values[:, 3:], f"{source} quaternions")
        demo.values[:, 3:] = hemisphere_continuous(q)
    return demo


def load_demo(path) -> Demo:
    """Load one single-arm demonstration from a ``.csv`` or ``.npz`` file."""
    path = Path(path)
    return _demo_from_columns(_columns_from(path), "", str(path))


def load_dual_arm_demo(path, right_path=None) -> tuple[Demo, Demo]:
    """Load a dual-arm demonstration: two files, or one with ``left_``/``right_`` columns.

    Returns
    -------
    (left, right) : tuple of Demo
    """
    if right_path is not None:
        left, right = load_demo(path), load_demo(right_path)
    else:
        cols = _columns_from(Path(path))
        left = _demo_from_columns(cols, "left_", str(path))
        right = _demo_from_columns(cols, "right_", str(path))
    if left.t.size != right.t.size or not np.allclose(left.t, right.t):
        raise DrakeLfdError("path: the left and right recordings must share their time stamps")
    return left, right


def save_demo(path, demo: Demo) -> None:
    """Write a demonstration in the CSV format (with ``phase`` if present)."""
    path = Path(path)
    header = list(demo.columns) + ["time"] + (["phase"] if demo.phases is not None else [])
    tmp = path.with_suffix(path.suffix + ".tmp")
    with open(tmp, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        for i in range(demo.t.size):
            row = [f"{v:.9g}" for v in demo.values[i]] + [f"{demo.t[i]:.9g}"]
            if demo.phases is not None:
                row.append(demo.phases[i])
            w.writerow(row)
    tmp.replace(path)  # nothing half-written is left under the real name


def resample(t, values, n_or_t, is_pose: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Resample a demonstration onto a uniform grid of n samples or onto given times.

    Positions (and any non-pose columns) are interpolated linearly; for pose
    rows (M == 7) the quaternion is interpolated by slerp.

    Returns
    -------
    (t_new (K,), values_new (K, M))
    """
    t, values = validate_demo(t, values, "values")
    if np.isscalar(n_or_t):
        n = int(n_or_t)
        if n < 2:
            raise DrakeLfdError(f"n: need at least 2 samples, got {n}")
        t_new = np.linspace(t[0], t[-1], n)
    else:
        t_new = validate_times(n_or_t, "t_new")
        if t_new[0] < t[0] - 1e-12 or t_new[-1] > t[-1] + 1e-12:
            raise DrakeLfdError(f"t_new: spans [{t_new[0]:.6g}, {t_new[-1]:.6g}] outside the demo's [{t[0]:.6g}, {t[-1]:.6g}]")
        t_new = np.clip(t_new, t[0], t[-1])
    if is_pose is None:
        is_pose = values.shape[1] == 7
    out = np.empty((t_new.size, values.shape[1]))
    ncols = 3 if is_pose else values.shape[1]
    for j in range(ncols):
        out[:, j] = np.interp(t_new, t, values[:, j])
    if is_pose:
        q = hemisphere_continuous(as_unit_quaternions(values[:, 3:], "values quaternions"))
        out[:, 3:] = hemisphere_continuous(Slerp(t, Rotation.from_quat(q))(t_new).as_quat())
    return t_new, out
