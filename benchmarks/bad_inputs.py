"""Bad inputs to every entry point, run as a new user would: exit status, message, and whether a traceback showed.

Each case runs the command line in a subprocess (in a scratch directory with
the bad files it needs) and records its exit status, the line that answers
it (``error: ...``, or the ``note:`` that says what happened), whether any
``Traceback`` appeared, and how long the answer took.  Prints a Markdown
table (``--write docs/bad_inputs.md`` writes it there too) and exits 1 if any
case printed a traceback or got an exit status other than the one expected.

    python benchmarks/bad_inputs.py --write docs/bad_inputs.md
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
PICK = [PY, str(ROOT / "diagrams" / "pick_and_place.py")]
TRANSPORT = [PY, str(ROOT / "diagrams" / "human_robot_transport.py")]
CLI = [PY, "-m", "drake_lfd.cli"]


@dataclass(frozen=True)
class Case:
    entry: str       # which entry point (for the table)
    args: tuple      # its arguments; "{d}" is the scratch directory
    expect: int = 2  # the exit status a correct program gives
    what: str = ""   # the class of bad input

    def argv(self, d: Path) -> list:
        base = {"pick_and_place": PICK + ["--kinematic"], "pick_and_place (physical)": PICK,
                "transport": TRANSPORT, "demo": CLI + ["demo"], "compare-2d": CLI + ["compare-2d"],
                "synth-hands": CLI + ["synth-hands"]}[self.entry]
        return base + [a.replace("{d}", str(d)) for a in self.args]


P, PP, T, D, C, S = "pick_and_place", "pick_and_place (physical)", "transport", "demo", "compare-2d", "synth-hands"
TIN = ("--source", "video", "--input", "{d}/dummy.avi", "--no-meshcat")
CASES = [
    # numbers
    Case(P, ("--duration", "0"), what="number"),
    Case(P, ("--duration", "-3"), what="number"),
    Case(P, ("--duration", "nan"), what="number"),
    Case(P, ("--duration", "inf"), what="number"),
    Case(P, ("--duration", "1e12"), what="number"),
    Case(PP, ("--duration", "1e12"), what="number"),
    Case(P, ("--duration", "abc"), what="number (argparse)"),
    Case(P, ("--seed", "-1"), what="number"),
    Case(P, ("--seed", "1.5"), what="number (argparse)"),
    Case(P, ("--box-width", "0"), what="number"),
    Case(P, ("--box-width", "nan"), what="number"),
    Case(P, ("--press-depth", "1"), what="number"),
    Case(P, ("--carry-speed-limit", "0"), what="number"),
    Case(P, ("--follower-goal-yaw", "1000"), what="number"),
    # goals
    Case(P, ("--goal", "high_front@abc"), what="goal"),
    Case(P, ("--goal", "high_front@nan"), what="goal"),
    Case(P, ("--goal", "high_front@-1"), what="goal"),
    Case(P, ("--goal", "low_back@4,high_front@2"), what="goal order"),
    Case(P, ("--goal", "nowhere@0"), what="goal"),
    Case(P, ("--goal", ","), what="goal"),
    Case(P, ("--goal", "@3"), what="goal"),
    Case(P, ("--kinematic", "--goal", "high_front@0,high_back+dx0.6@4.5"), what="goal out of reach"),
    Case(PP, ("--allow-unreachable",), what="flag without its mode"),
    Case(P, ("--wait-for-start",), what="flag without its mode"),
    # files
    Case(P, ("--scenario", "{d}/binary.yaml"), what="file"),
    Case(P, ("--scenario", "{d}/empty.yaml"), what="file"),
    Case(P, ("--scenario", "{d}/list.yaml"), what="file"),
    Case(P, ("--scenario", "{d}/missing.yaml"), what="file"),
    Case(PP, ("--sim", "{d}/step1.yaml"), what="file (value)"),
    Case(PP, ("--sim", "{d}/binary.yaml"), what="file"),
    Case(P, ("--demo", "nosuch"), what="file"),
    Case(P, ("--demo", "../demos/box_demo"), what="file"),
    # outputs
    Case(P, ("--html", "/proc/x.html"), what="output path"),
    Case(P, ("--summary", "{d}/afile/s.json", "--no-meshcat"), what="output path"),
    Case(P, ("--summary", "{d}", "--no-meshcat"), what="output path"),
    Case(P, ("--summary", "{d}/s.txt", "--no-meshcat"), what="output path"),
    Case(P, ("--html", "{d}/r.html", "--no-meshcat"), what="output without viewer"),
    Case(P, ("--trace", "{d}/t.csv", "--no-meshcat"), what="output without source"),
    Case(P, ("--cache-dir", "/proc/cache", "--no-meshcat"), what="output path"),
    # --host
    Case(P, ("--host", "0.0.0.0"), what="host"),
    Case(P, ("--host", "*"), what="host"),
    Case(P, ("--host", "8.8.8.8"), what="host"),
    Case(P, ("--host", "8.8.8.8", "--allow-remote"), what="host"),
    Case(P, ("--host", "no-such-host.invalid"), what="host"),
    # transport
    Case(T, ("--source", "video", "--input", "{d}/missing.avi"), what="file"),
    Case(T, ("--source", "video", "--input", "{d}/empty.avi"), what="file"),
    Case(T, ("--source", "keypoints", "--input", "{d}/binary.csv"), what="file"),
    Case(T, ("--source", "video", "--input", "{d}"), what="file"),
    Case(T, TIN + ("--max-speed", "0"), what="number"),
    Case(T, TIN + ("--max-angular-speed", "inf"), what="number"),
    Case(T, TIN + ("--hold-timeout", "nan"), what="number"),
    Case(T, TIN + ("--max-orientation-change", "400"), what="number"),
    Case(T, TIN + ("--cv-threads", "-1"), what="number"),
    Case(T, TIN + ("--duration", "0"), what="number"),
    Case(T, TIN + ("--seed", "-5"), what="number"),
    Case(T, TIN + ("--plot", "/proc/p.png"), what="output path"),
    Case(T, TIN + ("--camera", "{d}/binary.yaml"), what="file"),
    Case(T, TIN + ("--perception", "{d}/empty.yaml"), what="file"),
    Case(T, ("--source", "video", "--input", "{d}/dummy.avi", "--host", "0.0.0.0"), what="host"),
    Case(T, TIN + ("--html", "{d}/t.html"), what="output without viewer"),
    # drake-lfd demo
    Case(D, ("--demo", "{d}/binary.csv", "--out", "{d}/o"), what="file"),
    Case(D, ("--demo", "{d}/badcell.csv", "--out", "{d}/o"), what="file (cell)"),
    Case(D, ("--demo", "{d}/big.csv", "--out", "{d}/o"), what="file (value)"),
    Case(D, ("--demo", "{d}/empty.csv", "--out", "{d}/o"), what="file"),
    Case(D, ("--demo", "{d}/header.csv", "--out", "{d}/o"), what="file"),
    Case(D, ("--demo", "{d}/missing.csv", "--out", "{d}/o"), what="file"),
    Case(D, ("--demo", "{d}/demo.txt", "--out", "{d}/o"), what="file"),
    Case(D, ("--out", "/proc/d"), what="output path"),
    Case(D, ("--out", "{d}/afile"), what="output path"),
    Case(D, ("--seed", "-1", "--out", "{d}/o"), what="number"),
    # compare-2d
    Case(C, ("--out", "/proc/c2d"), what="output path"),
    Case(C, ("--out", "{d}/c", "--envs", "0"), what="number"),
    Case(C, ("--out", "{d}/c", "--jobs", "0"), what="number"),
    Case(C, ("--out", "{d}/c", "--seed", "-1"), what="number"),
    Case(C, ("--out", "{d}/c", "--methods", "nope"), what="name"),
    Case(C, ("--out", "{d}/c", "--set", "garbage"), what="name"),
    # synth-hands
    Case(S, ("--out", "/proc/s"), what="output path"),
    Case(S, ("--out", "{d}/s", "--duration", "0"), what="number"),
    Case(S, ("--out", "{d}/s", "--fps", "nan"), what="number"),
    Case(S, ("--out", "{d}/s", "--drop-fraction", "2"), what="number"),
    Case(S, ("--out", "{d}/s", "--video-name", "x.txt"), what="name"),
    Case(S, ("--out", "{d}/s", "--video-name", "../x.avi"), what="name"),
    Case(S, ("--out", "{d}/s", "--seed", "-1"), what="number"),
]
#: cases that run to the end (slow): what happens when the input is bad but usable
RUN_CASES = [
    Case(T, ("--source", "video", "--input", "{d}/truncated/hands.avi", "--no-meshcat", "--summary",
             "{d}/truncated.json"), expect=0, what="truncated video (a note)"),
    Case(PP, ("--duration", "1", "--no-meshcat", "--summary", "{d}/short.json"), expect=3,
         what="run shorter than the grasp (strict JSON, null + why)"),
]


def make_files(d: Path, with_video: bool) -> None:
    """The bad files the cases read."""
    (d / "binary.yaml").write_bytes(bytes(range(256)) * 4)
    (d / "binary.csv").write_bytes(b"x,y\x00\xff\xfe" + bytes(range(256)))
    (d / "empty.yaml").write_text("")
    (d / "empty.csv").write_text("")
    (d / "empty.avi").write_bytes(b"")
    (d / "dummy.avi").write_bytes(b"RIFF not really a video")
    (d / "header.csv").write_text("x,y,z,qx,qy,qz,qw,time\n")
    (d / "list.yaml").write_text("- one\n- two\n")
    (d / "afile").write_text("a file, not a directory\n")
    (d / "demo.txt").write_text("1,2\n")
    sim = (ROOT / "models" / "scenarios" / "physical_simulation.yaml").read_text().splitlines()
    (d / "step1.yaml").write_text("\n".join("time_step: 1.0" if ln.startswith("time_step:") else ln for ln in sim))
    rows = ["x,y,z,qx,qy,qz,qw,time"] + [f"{0.01 * k},{0.02 * k},0,0,0,0,1,{0.05 * k}" for k in range(40)]
    bad = list(rows)
    bad[5] = bad[5].replace(f"{0.02 * 4}", "abc", 1)
    (d / "badcell.csv").write_text("\n".join(bad) + "\n")
    big = list(rows)
    big[7] = big[7].replace(f"{0.02 * 6}", "1e300", 1)
    (d / "big.csv").write_text("\n".join(big) + "\n")
    if with_video:
        subprocess.run(CLI + ["synth-hands", "--out", str(d / "truncated"), "--duration", "3", "--hold-start", "1",
                              "--quiet"], check=True, capture_output=True, cwd=d)
        v = d / "truncated" / "hands.avi"
        data = v.read_bytes()
        v.write_bytes(data[: len(data) // 8])


def answer_line(stderr: str, stdout: str) -> str:
    lines = [ln.strip() for ln in (stderr + "\n" + stdout).splitlines() if ln.strip()]
    for key in ("error:", "note: input:", "undefined", "target missed"):
        hit = [ln for ln in lines if key in ln]
        if hit:
            return hit[0]
    return lines[-1] if lines else ""


def run_case(case: Case, d: Path, timeout: float) -> dict:
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    try:
        p = subprocess.run(case.argv(d), capture_output=True, text=True, timeout=timeout, cwd=d, env=env)
        rc, out, err = p.returncode, p.stdout, p.stderr
    except subprocess.TimeoutExpired:
        rc, out, err = None, "", f"timed out after {timeout:g} s"
    secs = time.perf_counter() - t0
    msg = answer_line(err, out)
    summary = next((a.replace("{d}", str(d)) for a in case.args if a.endswith(".json")), None)
    if summary is not None:
        msg = _summary_note(Path(summary)) + " | " + msg
    return {"case": case, "rc": rc, "message": msg.replace(str(d), "DIR").replace(str(ROOT), "REPO"), "traceback": "Traceback" in err,
            "seconds": secs}


def _summary_note(path: Path) -> str:
    """Whether the run's summary is strict JSON, and which metrics it leaves undefined (and why, for the first)."""
    if not path.exists():
        return "no summary written"

    def refuse(name):
        raise ValueError(name)

    try:
        s = json.loads(path.read_text(), parse_constant=refuse)
    except ValueError as e:
        return f"summary is not strict JSON ({e})"
    undefined = s.get("undefined") or {}
    if not undefined:
        return "summary strict JSON, every metric defined"
    first = next(iter(undefined))
    return (f"summary strict JSON; null: {', '.join(undefined)} ({first}: {undefined[first]})")


def table(results) -> str:
    lines = ["| # | entry point | class | arguments | exit | expected | traceback | s | answer |",
             "|---:|---|---|---|---:|---:|---|---:|---|"]
    for i, r in enumerate(results, 1):
        c = r["case"]
        args = " ".join(a if " " not in a else repr(a) for a in c.args).replace("{d}", "DIR")
        msg = r["message"].replace("|", "\\|")
        lines.append(f"| {i} | {c.entry} | {c.what} | `{args}` | {r['rc']} | {c.expect} | "
                     f"{'YES' if r['traceback'] else 'no'} | {r['seconds']:.1f} | {msg} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--write", type=Path, default=None, help="also write the table (Markdown) to this file")
    ap.add_argument("--no-runs", action="store_true", help="skip the cases that run to the end (slow)")
    ap.add_argument("--timeout", type=float, default=300.0, help="seconds per case (default: %(default)s)")
    args = ap.parse_args(argv)
    cases = CASES + ([] if args.no_runs else RUN_CASES)
    d = Path(tempfile.mkdtemp(prefix="bad_inputs_"))
    try:
        make_files(d, with_video=not args.no_runs)
        results = []
        for c in cases:
            results.append(run_case(c, d, args.timeout))
            r = results[-1]
            print(f"{len(results):3d} rc={r['rc']} tb={r['traceback']} {r['seconds']:.1f}s {c.entry} {c.args}",
                  file=sys.stderr, flush=True)
    finally:
        shutil.rmtree(d, ignore_errors=True)
    text = table(results)
    tracebacks = sum(r["traceback"] for r in results)
    wrong = sum(r["rc"] != r["case"].expect for r in results)
    foot = (f"\n\n{len(results)} cases: {tracebacks} tracebacks, {wrong} with an exit status other than the "
            f"expected one; median answer time {sorted(r['seconds'] for r in results)[len(results) // 2]:.1f} s "
            f"(wall time of the whole subprocess, Python and pydrake imports included, on the machine of the run, "
            f"{os.cpu_count()} cores, shared).\n")
    print(text + foot)
    if args.write:
        head = ("# Bad inputs: every entry point's answer\n\nGenerated by `python benchmarks/bad_inputs.py --write "
                "docs/bad_inputs.md` (each case a subprocess; DIR is its scratch directory). Exit status 2: refused "
                "before the run (a DrakeLfdError naming the argument, the value and what was expected, or argparse's "
                "own usage error for a value of the wrong type); 3: the run missed a target; 0: ran, with a note.\n\n")
        from drake_lfd.files import write_atomic

        write_atomic(args.write, head + text + foot)
    return 1 if tracebacks or wrong else 0


if __name__ == "__main__":
    raise SystemExit(main())
