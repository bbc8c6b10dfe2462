"""``drake-lfd synth-hands``: write a synthetic human-hand sequence (video + keypoints + truth).

Example::

    drake-lfd synth-hands --out synth_hands --duration 6 --drop-fraction 0.1 \\
        --occlusion-fraction 0.1 --long-occlusion 0.8 --seed 0
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from drake_lfd.checks import Number, OutputDir, Seed, check_args
from drake_lfd.errors import DrakeLfdError

_FRACTION = Number(lo=0.0, hi=1.0, hi_open=True)
#: every value flag of ``synth-hands`` (the generator's config checks how they combine)
RULES = {"out": OutputDir(), "duration": Number(lo=0.0, lo_open=True, hi=3600.0, unit="s"),
         "fps": Number(lo=0.0, lo_open=True, hi=1000.0, unit="frames/s"), "hold_start": Number(lo=0.0, unit="s"),
         "seed": Seed(), "drop_fraction": _FRACTION, "occlusion_fraction": _FRACTION,
         "long_occlusion": Number(lo=0.0, unit="s"), "long_occlusion_at": Number(unit="s"),
         "blur": Number(lo=0.0, hi=100.0, unit="px"), "noise": Number(lo=0.0, hi=255.0, unit="grey levels"),
         "marker_length": Number(lo=0.0, lo_open=True, hi=1.0, unit="m")}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from drake_lfd.perception.synth import SynthConfig

    d = SynthConfig()
    parser.description = __doc__.splitlines()[0]
    parser.add_argument("--out", default="synth_hands", help="output directory (default: %(default)s)")
    parser.add_argument("--camera", default=None,
                        help="camera YAML (default: models/cameras/adam_head_d435i.yaml)")
    parser.add_argument("--video-name", default="hands.avi",
                        help="video file name; .avi is MJPG, .mp4 is mp4v (default: %(default)s)")
    parser.add_argument("--duration", type=float, default=d.duration, help="seconds (default: %(default)s)")
    parser.add_argument("--fps", type=float, default=d.fps, help="frames per second (default: %(default)s)")
    parser.add_argument("--hold-start", type=float, default=d.hold_start,
                        help="seconds the person stands still before carrying (default: %(default)s)")
    parser.add_argument("--seed", type=int, default=d.seed, help="random seed (default: %(default)s)")
    parser.add_argument("--drop-fraction", type=float, default=d.drop_fraction,
                        help="fraction of frames dropped, written black (default: %(default)s)")
    parser.add_argument("--occlusion-fraction", type=float, default=d.occlusion_fraction,
                        help="fraction of frames with a marker partly covered by short occlusions (default: %(default)s)")
    parser.add_argument("--long-occlusion", type=float, default=d.long_occlusion,
                        help="seconds of one occlusion of both hands mid-sequence, 0 for none (default: %(default)s)")
    parser.add_argument("--long-occlusion-at", type=float, default=d.long_occlusion_at,
                        help="start of the long occlusion, s; negative: centred (default: %(default)s)")
    parser.add_argument("--blur", type=float, default=d.blur_sigma, help="Gaussian blur sigma, px (default: %(default)s)")
    parser.add_argument("--noise", type=float, default=d.noise_sigma,
                        help="pixel noise sigma, grey levels (default: %(default)s)")
    parser.add_argument("--marker-length", type=float, default=d.marker_length,
                        help="ArUco marker side, m (default: %(default)s)")
    parser.add_argument("--dictionary", default=d.dictionary, help="cv2.aruco dictionary (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")


def run(args) -> int:
    from drake_lfd.perception.camera import load_camera
    from drake_lfd.perception.synth import SynthConfig, write_synthetic

    try:
        check_args(args, RULES)
        if Path(args.video_name).suffix.lower() not in (".avi", ".mp4"):
            raise DrakeLfdError(f"--video-name: got {args.video_name!r}, expected a file name ending in .avi (MJPG) "
                                "or .mp4 (mp4v)")
        if Path(args.video_name).name != args.video_name:
            raise DrakeLfdError(f"--video-name: got {args.video_name!r}, expected a file name (no directory): the "
                                "video is written into --out")
        config = SynthConfig(duration=args.duration, fps=args.fps, seed=args.seed, hold_start=args.hold_start, drop_fraction=args.drop_fraction,
                             occlusion_fraction=args.occlusion_fraction, long_occlusion=args.long_occlusion,
                             long_occlusion_at=args.long_occlusion_at,
                             blur_sigma=args.blur, noise_sigma=args.noise, marker_length=args.marker_length,
                             dictionary=args.dictionary)
        camera = load_camera(args.camera)
        out = write_synthetic(args.out, config, camera, video_name=args.video_name,
                              progress=None if args.quiet else sys.stderr)
    except DrakeLfdError as err:
        print(f"drake-lfd synth-hands: error: {err}", file=sys.stderr)
        return 2
    ev = out.events
    print(f"wrote {out.n_frames} frames to {out.directory}: {out.video.name}, {out.keypoints.name}, "
          f"{out.truth_left.name}, {out.truth_right.name}, {out.truth_box.name}, {out.frames.name}, {out.meta.name}")
    print(f"dropped {int(ev['dropped'].sum())}, occluded left {int(ev['occluded_left'].sum())}, "
          f"right {int(ev['occluded_right'].sum())}")
    return 0
