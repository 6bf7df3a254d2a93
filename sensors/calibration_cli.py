"""``agentic-diffusion calibrate intrinsics|top-view``: the command-line face of ``sensors.calibration``.

    agentic-diffusion calibrate intrinsics --images DIR --board chessboard --squares 9x6 --square-mm 25 --out K.yaml
    agentic-diffusion calibrate top-view --image floor.png --markers markers.yaml --intrinsics K.yaml --out top.yaml
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

from sensors.calibration import (
    DEFAULT_DICTIONARY,
    MAX_RMS_PX,
    MAX_TOP_RMS_PX,
    MIN_VIEWS,
    BoardSpec,
    CalibrationError,
    calibrate_intrinsics,
    calibrate_top_view,
    list_images,
    load_intrinsics,
    load_markers,
    write_intrinsics,
    write_top_view,
)


def _squares(text: str) -> tuple[int, int]:
    try:
        cols, rows = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: write squares as COLUMNSxROWS, e.g. 9x6") from None
    return cols, rows


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="step", required=True, metavar="intrinsics|top-view")
    p = sub.add_parser("intrinsics", help="K, distortion and RMS error from chessboard/ChArUco images")
    p.add_argument("--images", type=Path, required=True, help="folder of board images from one camera mode")
    p.add_argument("--board", choices=("chessboard", "charuco"), required=True)
    p.add_argument("--squares", type=_squares, required=True, help="squares COLUMNSxROWS (not inner corners)")
    p.add_argument("--square-mm", type=float, required=True, help="side of one square [mm]")
    p.add_argument("--marker-mm", type=float, help="ChArUco: side of a marker [mm] (default 0.75 x square)")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco: ArUco dictionary of the board")
    p.add_argument("--min-views", type=int, default=MIN_VIEWS)
    p.add_argument("--max-rms", type=float, default=MAX_RMS_PX, help="refuse above this RMS error [px]")
    p.add_argument("--free-k3", action="store_true", help="fit k3 too (wide-angle lenses; needs boards in the "
                                                          "image corners)")
    p.add_argument("--out", type=Path, default=Path("intrinsics.yaml"))
    t = sub.add_parser("top-view", help="the top camera's pose from ArUco markers at surveyed floor positions")
    t.add_argument("--image", type=Path, required=True, help="one image of the floor with the markers")
    t.add_argument("--markers", type=Path, required=True,
                   help=f"markers.yaml: dictionary (default {DEFAULT_DICTIONARY}), marker_size_m, markers: "
                        "[{id, x, y, z, yaw}]")
    t.add_argument("--intrinsics", type=Path, required=True, help="the `calibrate intrinsics` file of this camera")
    t.add_argument("--max-rms", type=float, default=MAX_TOP_RMS_PX, help="refuse above this RMS error [px]")
    t.add_argument("--out", type=Path, default=Path("top_view.yaml"))


def run(args: argparse.Namespace) -> int:
    try:
        if args.step == "intrinsics":
            board = BoardSpec(args.board, args.squares, args.square_mm / 1000.0,
                              (args.marker_mm or 0.75 * args.square_mm) / 1000.0, args.dictionary)
            images = list_images(args.images)
            print(f"calibrating from {len(images)} images ...", file=sys.stderr)
            intr, views = calibrate_intrinsics(images, board, min_views=args.min_views, max_rms_px=args.max_rms,
                                               free_k3=args.free_k3)
            write_intrinsics(args.out, intr, board=f"{args.board} {args.squares[0]}x{args.squares[1]} "
                                                    f"{args.square_mm:g} mm", views=views)
            K = intr.K
            print(f"{views} views, RMS {intr.rms_px:.3f} px; fx {K[0, 0]:.2f} fy {K[1, 1]:.2f} cx {K[0, 2]:.2f} "
                  f"cy {K[1, 2]:.2f}; distortion {' '.join(f'{v:.4f}' for v in intr.dist)} -> {args.out}")
            return 0
        cal = calibrate_top_view(args.image, load_markers(args.markers), load_intrinsics(args.intrinsics),
                                 max_rms_px=args.max_rms)
        write_top_view(args.out, cal)
        down = math.degrees(math.acos(max(-1.0, min(1.0, -float(cal.R_wc[2, 2])))))
        x, y, z = cal.t_wc
        print(f"{len(cal.marker_ids)} markers, RMS {cal.rms_px:.3f} px; camera at ({x:.3f}, {y:.3f}, {z:.3f}) m, "
              f"optical axis {down:.1f} deg from straight down -> {args.out}")
        return 0
    except CalibrationError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
