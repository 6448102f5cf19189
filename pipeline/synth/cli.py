"""``panoplan synth``: generate a synthetic tour (procedural home, panoramas, exact ground truth)."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from pipeline.synth.generate import (
    MAX_ROOMS,
    ZIND_LIKE_ROOMS,
    SynthOptions,
    generate_tour,
    zind_like,
)


def _range(text: str) -> tuple[int, int]:
    try:
        lo, _, hi = text.partition("-")
        return int(lo), int(hi or lo)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not MIN-MAX, e.g. 1-3") from None


def _size(text: str) -> tuple[int, int]:
    try:
        w, h = text.lower().split("x")
        return int(w), int(h)
    except ValueError:
        raise argparse.ArgumentTypeError(f"'{text}' is not WIDTHxHEIGHT, e.g. 1024x512") from None


def add_parser(subparsers) -> argparse.ArgumentParser:
    parser = subparsers.add_parser(
        "synth",
        help="generate a synthetic tour: procedural home, 360 panoramas, exact ground truth",
        description=(
            "Write TOUR_DIR with panos/*.jpg, a ZInD-format zind_data.json and HorizonNet-format "
            "horizon_net/<stem>.json, deterministically from the seed."
        ),
    )
    parser.add_argument("--seed", type=int, required=True, help="same seed and options, same bytes")
    parser.add_argument("--out", type=Path, required=True, metavar="TOUR_DIR")
    parser.add_argument(
        "--rooms",
        type=int,
        default=None,
        help=f"rooms on the floor (2..{MAX_ROOMS}; default 6, or drawn with --zind-like), "
        "before any small closets are carved from them",
    )
    parser.add_argument(
        "--zind-like",
        action="store_true",
        help=f"a floor as hard as a real one: {ZIND_LIKE_ROOMS[0]}-{ZIND_LIKE_ROOMS[1]} rooms "
        "drawn from the seed, reach-in closets and pantries carved from them, closets and "
        "hallways, every interior door one width, twin rooms, closets photographed from "
        "their doorway",
    )
    parser.add_argument(
        "--panos-per-room", type=_range, default=(1, 3), metavar="MIN-MAX", help="default 1-3"
    )
    parser.add_argument(
        "--size", type=_size, default=(1024, 512), metavar="WxH", help="default 1024x512"
    )
    parser.add_argument("--furnished", action="store_true", help="add furniture-like boxes")
    parser.add_argument(
        "--built-ins",
        action="store_true",
        help="kitchen counters, vanities and tubs in every home; the layouts follow their "
        "fronts, as real layouts are annotated",
    )
    parser.add_argument(
        "--corridors", action="store_true", help="hallways as narrow as real ones (1.1-1.45 m)"
    )
    parser.add_argument(
        "--doorway-share",
        type=float,
        default=None,
        metavar="SHARE",
        help="chance that a closet is photographed from its doorway, the camera outside it "
        "(default 0; 0.5 with --zind-like)",
    )
    parser.add_argument(
        "--small-closets",
        type=float,
        default=None,
        metavar="SHARE",
        help="chance that a bedroom or kitchen has a reach-in closet or pantry of 0.7-2.2 m² "
        "carved from a corner, photographed from its doorway (default 0; 0.5 with --zind-like)",
    )
    parser.add_argument(
        "--room-lighting",
        action="store_true",
        help="every room its own light (level, warm bulb to daylight), each pano exposed and"
        " white-balanced for its own room",
    )
    parser.add_argument(
        "--layout-noise",
        type=float,
        nargs="?",
        const=1.0,
        default=0.0,
        metavar="LEVEL",
        help="write horizon_net/ with realistic prediction errors; 1 (the default LEVEL) is "
        "calibrated to real HorizonNet predictions, 0 is exact",
    )
    parser.add_argument(
        "--jpeg-quality", type=int, default=None, help="default: drawn per pano, 82-95"
    )
    parser.add_argument("--preview", action="store_true", help="also write TOUR_DIR/preview.png")
    parser.add_argument(
        "--labels",
        action="store_true",
        help="also write labels/<stem>.png: per-pixel classes (1 own floor, 2 floor beyond a "
        "door, 3 ceiling, 4 wall, 5 window, 6 door leaf, 7 furniture)",
    )
    parser.set_defaults(func=run)
    return parser


def run(args: argparse.Namespace) -> int:
    options = SynthOptions(
        seed=args.seed,
        rooms=args.rooms if args.rooms is not None else 6,
        panos_per_room=args.panos_per_room,
        width=args.size[0],
        height=args.size[1],
        furnished=args.furnished,
        built_ins=args.built_ins,
        corridors=args.corridors,
        room_lighting=args.room_lighting,
        layout_noise=args.layout_noise,
        preview=args.preview,
        labels=args.labels,
        jpeg_quality=args.jpeg_quality,
    )
    if args.zind_like:
        options = zind_like(options, args.rooms)
    if args.doorway_share is not None:
        options = replace(options, doorway_share=args.doorway_share)
    if args.small_closets is not None:
        options = replace(options, small_closet_share=args.small_closets)
    try:
        result = generate_tour(args.out, options)
    except (ValueError, RuntimeError) as error:
        print(f"panoplan synth: {error}", file=sys.stderr)
        return 2
    n = len(result.truths)
    mean = sum(result.render_seconds) / max(n, 1)
    print(
        f"{args.out}: {len(result.home.rooms)} rooms, {n} panos, "
        f"{len(result.home.wdos)} doors/windows/openings; "
        f"{mean:.2f} s per pano, {result.total_seconds:.1f} s in all"
    )
    if options.preview:
        print(f"contact sheet: {args.out / 'preview.png'}")
    return 0
