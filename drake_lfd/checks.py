"""Checks of command-line arguments, made before the slow work (the fit, the simulation).

Every entry point (the two diagrams, ``drake-lfd demo``, ``compare-2d``,
``synth-hands``) checks all of its arguments and files here first, so a bad
value is answered in a second, not after a minute of fitting, and always the
same way: a :class:`~drake_lfd.errors.DrakeLfdError` whose message names the
flag, the value and what was expected, and exit status 2 (:func:`run_main`).

A rule is a callable ``rule(flag, value) -> value`` that returns the value
(normalized: a float, a :class:`~pathlib.Path`) or raises.  A command's rules
are a dict from the argparse destination to its rule, applied by
:func:`check_args`::

    check_args(args, {"duration": Number(lo=0, lo_open=True, hi=MAX_DURATION_S, optional=True, unit="s"),
                      "summary": OutputFile(optional=True)})

Pure Python: no pydrake, no numpy.
"""

from __future__ import annotations

import ipaddress
import math
import os
import socket
import sys
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path

from drake_lfd.errors import DrakeLfdError

#: the longest simulated run any diagram accepts (s): a day; longer is a typo, and would be a day of memory
MAX_DURATION_S = 86400.0
#: seeds are 32-bit unsigned (what every generator here accepts)
MAX_SEED = 2**32 - 1
#: how long a ``--host`` name may take to resolve (s); Drake's Meshcat would otherwise wait minutes
HOST_RESOLVE_TIMEOUT_S = 2.0
#: exit status of a command whose every result was computed but one of whose output files could not be written
EXIT_OUTPUT_FAILED = 5


def flag_name(dest: str) -> str:
    """``"box_width"`` -> ``"--box-width"`` (argparse's destination back to the flag a user typed)."""
    return "--" + dest.replace("_", "-")


def _show(value) -> str:
    return repr(value) if isinstance(value, str) else str(value)


@dataclass(frozen=True)
class Number:
    """A finite number in a range (``lo``/``hi`` inclusive unless ``lo_open``/``hi_open``); ``integer``: an int.

    ``optional``: None passes through (a flag whose default is computed later).
    """

    lo: float | None = None
    hi: float | None = None
    lo_open: bool = False
    hi_open: bool = False
    integer: bool = False
    optional: bool = False
    unit: str = ""

    def expected(self) -> str:
        kind = "an integer" if self.integer else "a finite number"
        parts = []
        if self.lo is not None:
            parts.append(f"{'>' if self.lo_open else '>='} {self.lo:.10g}")
        if self.hi is not None:
            parts.append(f"{'<' if self.hi_open else '<='} {self.hi:.10g}")
        unit = f" {self.unit}" if self.unit else ""
        return kind + (" " + " and ".join(parts) if parts else "") + unit

    def __call__(self, flag: str, value):
        if value is None and self.optional:
            return None
        try:
            x = float(value)
        except (TypeError, ValueError):
            raise DrakeLfdError(f"{flag}: got {_show(value)}, expected {self.expected()}") from None
        ok = math.isfinite(x)
        if ok and self.integer:
            ok = x == int(x)
        if ok and self.lo is not None:
            ok = x > self.lo if self.lo_open else x >= self.lo
        if ok and self.hi is not None:
            ok = x < self.hi if self.hi_open else x <= self.hi
        if not ok:
            raise DrakeLfdError(f"{flag}: got {_show(value)}, expected {self.expected()}")
        return int(x) if self.integer else x


def Seed() -> Number:
    """A seed of the random generators: an integer in [0, 2**32 - 1]."""
    return Number(lo=0, hi=MAX_SEED, integer=True)


def Duration(optional: bool = True) -> Number:
    """A simulated duration: > 0 and at most :data:`MAX_DURATION_S` seconds."""
    return Number(lo=0.0, lo_open=True, hi=MAX_DURATION_S, optional=optional, unit="s")


@dataclass(frozen=True)
class Choice:
    """One of ``choices``."""

    choices: tuple
    optional: bool = False

    def __call__(self, flag, value):
        if value is None and self.optional:
            return None
        if value not in self.choices:
            raise DrakeLfdError(f"{flag}: got {_show(value)}, expected one of {', '.join(map(str, self.choices))}")
        return value


def _probe_directory(flag: str, path: Path, directory: Path) -> None:
    """Raise unless a file can be created in ``directory`` (or, if missing, in its nearest existing ancestor)."""
    d = directory
    while not d.exists():
        if d.parent == d:
            break
        d = d.parent
    if not d.is_dir():
        raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a path under a directory, but {str(d)!r} is "
                            "not a directory")
    # A real file, not os.access: the superuser passes os.access on /proc, read-only mounts pass it too.
    try:
        fd, tmp = tempfile.mkstemp(dir=d, prefix=".drake-lfd-probe-")
        os.close(fd)
        os.unlink(tmp)
    except OSError as e:
        raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a writable location, but {str(d)!r} does not "
                            f"accept new files ({e.strerror or e})") from None


@dataclass(frozen=True)
class OutputFile:
    """A file this run will write: not a directory, and its directory (or where it would be made) writable.

    Nothing is created by the check (a probe file is made and removed).
    ``suffixes``: accepted file name endings (e.g. ``(".html",)``), any if empty.
    """

    optional: bool = True
    suffixes: tuple = ()

    def __call__(self, flag, value):
        if value is None and self.optional:
            return None
        if value is None or str(value) == "":
            raise DrakeLfdError(f"{flag}: got {_show(value)}, expected a file path")
        path = Path(value)
        if self.suffixes and path.suffix.lower() not in self.suffixes:
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a file name ending in "
                                f"{' or '.join(self.suffixes)}")
        if path.is_dir():
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a file, but it is a directory")
        if path.exists() and not os.access(path, os.W_OK):
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a writable file, but it is read-only")
        _probe_directory(flag, path, path.parent)
        return path


@dataclass(frozen=True)
class OutputDir:
    """A directory this run will write into: a directory if it exists, creatable if not (nothing is created)."""

    optional: bool = False

    def __call__(self, flag, value):
        if value is None and self.optional:
            return None
        if value is None or str(value) == "":
            raise DrakeLfdError(f"{flag}: got {_show(value)}, expected a directory path")
        path = Path(value)
        if path.exists() and not path.is_dir():
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a directory, but it is a file")
        _probe_directory(flag, path, path)
        return path


@dataclass(frozen=True)
class InputFile:
    """A file this run reads: exists, is a regular file, readable, not empty; ``text``: UTF-8 without NUL bytes.

    ``suffixes``: accepted endings, any if empty.  Only the first 64 KiB are read by the check.
    """

    optional: bool = False
    text: bool = False
    suffixes: tuple = ()
    what: str = "file"

    def __call__(self, flag, value):
        if value is None and self.optional:
            return None
        path = Path(value) if value is not None else None
        if path is None or not path.exists():
            raise DrakeLfdError(f"{flag}: got {_show(str(value) if value is not None else None)}, expected an "
                                f"existing {self.what}")
        if not path.is_file():
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a {self.what}, but it is not a regular file")
        if self.suffixes and path.suffix.lower() not in self.suffixes:
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a {self.what} ending in "
                                f"{' or '.join(self.suffixes)}")
        try:
            with open(path, "rb") as f:
                head = f.read(65536)
        except OSError as e:
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a readable {self.what} ({e.strerror})") from None
        if not head:
            raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a {self.what} with content, but it is empty")
        if self.text:
            check_text(flag, path, head)
        return path


def check_text(flag: str, path, head: bytes) -> None:
    """Raise unless ``head`` (the start of ``path``) is text: UTF-8, no NUL bytes."""
    if b"\0" in head:
        raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected a text {Path(path).suffix or 'file'}, but it "
                            "contains binary data (NUL bytes)")
    try:
        # A multi-byte character may be cut at the end of the sample.
        head.decode("utf-8") if len(head) < 65536 else head[:-4].decode("utf-8")
    except UnicodeDecodeError as e:
        raise DrakeLfdError(f"{flag}: got {str(path)!r}, expected UTF-8 text, but byte {e.start} is not") from None


def check_args(args, rules: dict) -> None:
    """Apply ``rules`` (``{dest: rule}``) to the argparse namespace ``args``, normalizing values in place.

    Destinations missing from ``args`` are skipped (a rule table can serve
    several commands).  The first bad value raises DrakeLfdError.
    """
    for dest, rule in rules.items():
        if hasattr(args, dest):
            setattr(args, dest, rule(flag_name(dest), getattr(args, dest)))


def goal_schedule_times(flag: str, items, times) -> list[float]:
    """The times of a goal schedule's items as floats: finite, in [0, MAX_DURATION_S], not decreasing.

    ``items``: the items as written (for messages); ``times``: their time
    texts ("" is 0).  A schedule out of time order is refused rather than
    re-sorted: the run and its summary then both follow the order written.
    """
    out = []
    for item, t in zip(items, times):
        text = str(t).strip()
        try:
            x = float(text) if text else 0.0
        except ValueError:
            raise DrakeLfdError(f"{flag}: got {item!r}, expected SLOT[+yawDEG]@TIME with TIME in seconds, but "
                                f"{text!r} is not a number") from None
        if not (math.isfinite(x) and 0.0 <= x <= MAX_DURATION_S):
            raise DrakeLfdError(f"{flag}: got {item!r}, expected a TIME >= 0 and <= {MAX_DURATION_S:g} s")
        if out and x < out[-1]:
            raise DrakeLfdError(f"{flag}: got {item!r} after an item at {out[-1]:g} s, expected the items in time "
                                "order (each TIME >= the one before)")
        out.append(x)
    return out


# ------------------------------------------------------------------- --host
ALL_INTERFACES = ("*", "0.0.0.0", "::", "")


def _resolve(host: str, timeout: float) -> list[str]:
    """The addresses of ``host``, or DrakeLfdError if it does not resolve within ``timeout`` seconds.

    getaddrinfo has no timeout of its own: it runs in a daemon thread that is
    abandoned if it is late (it ends by itself when the resolver gives up).
    """
    out: dict = {}

    def work():
        try:
            out["infos"] = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
        except (OSError, UnicodeError) as e:
            out["error"] = e

    th = threading.Thread(target=work, daemon=True)
    th.start()
    th.join(timeout)
    if th.is_alive():
        raise DrakeLfdError(f"--host: got {host!r}, expected a name that resolves, but it did not resolve within "
                            f"{timeout:g} s")
    if "error" in out:
        raise DrakeLfdError(f"--host: got {host!r}, expected a name or address that resolves "
                            f"({out['error']})")
    return sorted({info[4][0] for info in out["infos"]})


def _bindable(addr: str) -> bool:
    family = socket.AF_INET6 if ":" in addr else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as s:
            s.bind((addr, 0))
        return True
    except OSError:
        return False


def check_host(host: str, allow_remote: bool = False, timeout: float = HOST_RESOLVE_TIMEOUT_S,
               warn=None) -> str:
    """The Meshcat ``--host`` policy; returns ``host``.

    Loopback names and addresses (``localhost``, ``127.0.0.1``, ``::1``) are
    accepted.  Anything else -- every interface (``*``, ``0.0.0.0``) or an
    address of this machine on a network -- needs ``allow_remote`` and then
    prints a warning (to ``warn``, default stderr): the viewer has no
    authentication, anyone who can reach the port can watch and send it
    commands.  A name must resolve within ``timeout`` seconds, and a
    specific address must be one of this machine's (Drake could not bind
    another).
    """
    if not isinstance(host, str):
        raise DrakeLfdError(f"--host: got {host!r}, expected a host name or address")
    host = host.strip()
    warn = sys.stderr if warn is None else warn
    if host in ALL_INTERFACES:
        if not allow_remote:
            raise DrakeLfdError(f"--host: got {host!r} (every network interface), expected a loopback name or "
                                "address such as localhost; add --allow-remote to expose the viewer, which has no "
                                "authentication")
        print(f"warning: --host {host!r}: the Meshcat viewer listens on every network interface and has no "
              "authentication: anyone who can reach this machine's port can watch and control it", file=warn)
        return host
    addrs = _resolve(host, timeout)
    if not addrs:
        raise DrakeLfdError(f"--host: got {host!r}, expected a name that resolves, but it has no address")
    loopback = all(ipaddress.ip_address(a.split("%")[0]).is_loopback for a in addrs)
    if loopback:
        return host
    if not allow_remote:
        raise DrakeLfdError(f"--host: got {host!r} ({', '.join(addrs)}, not loopback), expected a loopback name or "
                            "address such as localhost; add --allow-remote to expose the viewer, which has no "
                            "authentication")
    if not any(_bindable(a) for a in addrs):
        raise DrakeLfdError(f"--host: got {host!r} ({', '.join(addrs)}), expected an address of this machine to "
                            "listen on, but none of them can be bound")
    print(f"warning: --host {host!r}: the Meshcat viewer listens on a network address and has no authentication: "
          "anyone who can reach it can watch and control it", file=warn)
    return host


# ------------------------------------------------------------------- running a command
def run_main(fn, *, prog: str) -> int:
    """``fn()`` (a command's body, returning its exit status) with every user error answered the one way.

    A :class:`DrakeLfdError` prints ``prog: error: message`` on stderr and
    returns 2; no traceback.  Anything else is a bug and propagates.
    """
    try:
        return int(fn() or 0)
    except DrakeLfdError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2


class Outputs:
    """Writes a run's output files one by one: one that fails is reported and the others are still written.

    ``write(flag, path, fn)`` calls ``fn(path)`` (which should write
    atomically); a failure is printed with the flag and the reason, and
    :attr:`failed` lists it.  :meth:`status` turns a run's exit status into
    :data:`EXIT_OUTPUT_FAILED` if any output was lost.
    """

    def __init__(self, stream=None):
        self.stream = sys.stderr if stream is None else stream
        self.failed: list[str] = []
        self.written: list[Path] = []

    def write(self, flag: str, path, fn) -> bool:
        if path is None:
            return True
        try:
            fn(path)
        except (OSError, DrakeLfdError, ValueError, RuntimeError) as e:
            reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
            print(f"error: {flag} {str(path)!r} could not be written: {reason}", file=self.stream)
            self.failed.append(f"{flag} {path}: {reason}")
            return False
        self.written.append(Path(path))
        print(f"wrote {path}", file=self.stream)
        return True

    def status(self, status: int = 0) -> int:
        """``status``, or :data:`EXIT_OUTPUT_FAILED` if an output was lost (it outranks a missed target: the
        file that would say so may be the one lost)."""
        return EXIT_OUTPUT_FAILED if self.failed else status
