"""The diagrams' command-line checks: every argument and file of ``diagrams/pick_and_place.py`` and
``diagrams/human_robot_transport.py``, before the fit and the simulation.

The rules are tables (``{argparse dest: rule}``, rules from :mod:`drake_lfd.checks`)
so a new flag gets its check by one line in the table of its diagram:
:data:`PICK_AND_PLACE_RULES` / :data:`TRANSPORT_RULES`, or a table of the
module that adds the flag, passed as ``extra``.  :func:`check_pick_and_place_args`
and :func:`check_transport_args` also check what involves several flags at
once (``--html`` needs a viewer, two outputs on one path) and the ``--host``
policy (:func:`drake_lfd.checks.check_host`).
"""

from __future__ import annotations

from pathlib import Path

from drake_lfd.checks import (
    MAX_DURATION_S,
    Choice,
    Duration,
    InputFile,
    Number,
    OutputDir,
    OutputFile,
    Seed,
    check_args,
    check_host,
)
from drake_lfd.errors import DrakeLfdError
from drake_lfd.systems.adam import models_dir
from drake_lfd.systems.lfd import TICK_HZ

_YAML = (".yaml", ".yml")


def _named_file(directory: str, suffix: str = ".yaml"):
    """A file given by path, or by a bare name looked up in ``models/<directory>/`` (as the loaders do)."""
    rule = InputFile(text=True, what=f"{suffix.lstrip('.').upper()} file")

    def check(flag, value):
        if value is None:
            return None
        path = Path(value)
        if not path.suffix and path.parent == Path(".") and not path.exists():
            path = models_dir() / directory / f"{path.name}{suffix}"
        rule(flag, path)
        return value

    return check


def _sim_file(flag, value):
    return value if value in (None, "scenario") else _named_file("scenarios")(flag, value)


def _demo_name(flag, value):
    """A recorded demonstration in ``models/demos``: its two arms' CSVs and its YAML, all readable text."""
    if not isinstance(value, str) or not value or "/" in value or value.startswith("."):
        raise DrakeLfdError(f"{flag}: got {value!r}, expected the name of a demonstration in models/demos")
    d = models_dir() / "demos"
    missing = [p.name for p in (d / f"{value}_left.csv", d / f"{value}_right.csv", d / f"{value}.yaml")
               if not p.is_file()]
    if missing:
        known = sorted(p.name[:-len(".yaml")] for p in d.glob("*.yaml"))
        raise DrakeLfdError(f"{flag}: got {value!r}, expected one of the demonstrations in models/demos "
                            f"({', '.join(known)}); missing {', '.join(missing)}")
    for p in (d / f"{value}_left.csv", d / f"{value}_right.csv", d / f"{value}.yaml"):
        InputFile(text=True, what="demonstration file")(flag, p)
    return value


#: every value flag of ``diagrams/pick_and_place.py``
PICK_AND_PLACE_RULES = {
    "scenario": _named_file("scenarios"),
    "sim": _sim_file,
    "box_width": Number(lo=0.0, lo_open=True, hi=2.0, optional=True, unit="m"),
    "press_depth": Number(lo=0.0, hi=0.05, optional=True, unit="m"),
    "follower_goal_yaw": Number(lo=-180.0, hi=180.0, unit="deg"),
    "demo": _demo_name,
    "duration": Duration(),
    "html": OutputFile(suffixes=(".html", ".htm")),
    "summary": OutputFile(suffixes=(".json",)),
    "trace": OutputFile(suffixes=(".csv",)),
    "seed": Seed(),
    "cache_dir": OutputDir(optional=True),
    "carry_speed_limit": Number(lo=0.0, lo_open=True, hi=10.0, optional=True, unit="m/s"),
    # --swap's items and the flag combinations are checked in prepare_task
    "goal_stream": InputFile(optional=True, text=True, suffixes=(".csv",), what="goal stream CSV"),
    "leader": Choice(("left", "right")),
    # the cycles' combinations are checked in prepare_task
    "cycles": Number(lo=1, hi=100000, integer=True, optional=True),
    "soak": Number(lo=0.0, lo_open=True, hi=MAX_DURATION_S / 60.0, optional=True, unit="simulated minutes"),
    "soak_seed": Seed(),
}

#: every value flag of ``diagrams/human_robot_transport.py``
TRANSPORT_RULES = {
    "input": InputFile(what="hand input file"),
    "camera": _named_file("cameras"),
    "perception": InputFile(optional=True, text=True, what="YAML file"),
    "html": OutputFile(suffixes=(".html", ".htm")),
    "summary": OutputFile(suffixes=(".json",)),
    "plot": OutputFile(suffixes=(".png",)),
    "duration": Duration(),
    "max_speed": Number(lo=0.0, lo_open=True, hi=5.0, unit="m/s"),
    "max_angular_speed": Number(lo=0.0, lo_open=True, hi=20.0, unit="rad/s"),
    "max_orientation_change": Number(lo=0.0, lo_open=True, hi=180.0, unit="deg"),
    "hold_timeout": Number(lo=1.0 / TICK_HZ, hi=MAX_DURATION_S, unit="s"),
    "demo": _demo_name,
    "seed": Seed(),
    "cv_threads": Number(lo=0, hi=256, integer=True),
}

#: the outputs a diagram may write, by dest (for the checks that involve several)
_OUTPUTS = ("html", "summary", "trace", "plot")


def _check_outputs(args) -> None:
    given = [(d, Path(getattr(args, d)).resolve()) for d in _OUTPUTS if getattr(args, d, None) is not None]
    seen = {}
    for dest, path in given:
        if path in seen:
            raise DrakeLfdError(f"--{dest}: got {str(getattr(args, dest))!r}, the same file as --{seen[path]}; "
                                "expected a file of its own (one would overwrite the other)")
        seen[path] = dest
    if getattr(args, "html", None) is not None and getattr(args, "no_meshcat", False):
        raise DrakeLfdError(f"--html: got {str(args.html)!r} with --no-meshcat, expected a viewer to record: "
                            "the replay is Meshcat's; drop --no-meshcat or --html")


def _check_viewer(args) -> None:
    if not getattr(args, "no_meshcat", False) and hasattr(args, "host"):
        args.host = check_host(args.host, allow_remote=getattr(args, "allow_remote", False))


def check_pick_and_place_args(args, extra: dict | None = None) -> None:
    """Check ``diagrams/pick_and_place.py``'s arguments (and ``extra`` rules) in place; DrakeLfdError if bad."""
    check_args(args, {**PICK_AND_PLACE_RULES, **(extra or {})})
    if getattr(args, "trace", None) is not None and getattr(args, "kinematic", False):
        raise DrakeLfdError(f"--trace: got {str(args.trace)!r} with --kinematic, expected a physical run: the "
                            "per-tick trace (slip, tilt, contact) is of the physical plant; drop one of the two")
    if getattr(args, "soak", None) is not None and getattr(args, "html", None) is not None:
        raise DrakeLfdError(f"--html: got {str(args.html)!r} with --soak, expected a run that records: a soak never "
                            "records (its memory must stay flat); drop one of the two")
    _check_outputs(args)
    _check_viewer(args)


def check_transport_args(args, extra: dict | None = None) -> None:
    """Check ``diagrams/human_robot_transport.py``'s arguments (and ``extra`` rules) in place."""
    check_args(args, {**TRANSPORT_RULES, **(extra or {})})
    if args.source == "keypoints":
        InputFile(text=True, suffixes=(".csv",), what="keypoint CSV")("--input", args.input)
    _check_outputs(args)
    _check_viewer(args)


def add_host_arguments(ap) -> None:
    """``--host`` and ``--allow-remote``, with the policy in their help."""
    ap.add_argument("--host", default="localhost",
                    help="Meshcat host to bind (default: localhost); loopback only unless --allow-remote")
    ap.add_argument("--allow-remote", action="store_true",
                    help="allow a --host that is not loopback (every interface, or a network address): the viewer "
                         "has no authentication, anyone who reaches the port can watch and control it")
