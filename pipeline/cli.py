"""The ``panoplan`` command line: thin wrappers over the stage functions."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pydantic import ValidationError

from pipeline import __version__
from pipeline.conventions import DEFAULT_CAMERA_HEIGHT_M
from pipeline.data import ModelError, TourError
from pipeline.options import ReconstructOptions
from pipeline.tour import LAYOUT_SOURCES


class StageProgress:
    """One progress bar per stage on a terminal; plain lines elsewhere."""

    def __init__(self, enabled: bool = True):
        from tqdm import tqdm

        self._tqdm = tqdm
        self.enabled = enabled
        self.terminal = sys.stderr.isatty()
        self.bar = None
        self.stage = None

    def __call__(self, stage: str, fraction: float) -> None:
        if not self.enabled:
            return
        if stage != self.stage:
            self.close()
            self.stage = stage
            self.bar = self._tqdm(
                total=1000,
                desc=f"{stage:>10}",
                unit="",
                bar_format="{desc} {percentage:3.0f}%|{bar}| {elapsed}",
            )
        self.bar.n = int(round(1000 * min(max(fraction, 0.0), 1.0)))
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _georef(text: str | None) -> dict | None:
    """``LAT,LON[,HEADING]`` -> the ``georef`` option (pydantic checks the numbers)."""
    if text is None:
        return None
    parts = [p.strip() for p in text.split(",")]
    if len(parts) not in (2, 3):
        raise ValueError("--georef: give LAT,LON or LAT,LON,HEADING_DEG")
    return dict(zip(("latitude", "longitude", "heading_deg"), parts, strict=False))


def _reconstruct(args: argparse.Namespace) -> int:
    from pipeline.run import reconstruct

    try:
        options = ReconstructOptions(
            layouts=args.layouts,
            verifier=args.verifier,
            model=args.model,
            threshold=args.threshold,
            assembly=args.assembly,
            camera_height_m=args.camera_height_m,
            zind_layout=args.zind_layout,
            area_units=args.area_units,
            georef=_georef(args.georef),
        )
    except (ValidationError, ValueError) as error:
        print(f"panoplan reconstruct: invalid option: {error}", file=sys.stderr)
        return 2
    if args.jobs is not None and args.jobs < 1:
        print("panoplan reconstruct: invalid option: --jobs must be at least 1", file=sys.stderr)
        return 2
    progress = StageProgress(enabled=not args.quiet)
    try:
        report = reconstruct(
            args.tour_dir,
            args.out,
            options,
            progress=progress,
            resume=args.resume,
            decisions=args.decisions,
            processes=args.jobs,
        )
    finally:
        progress.close()
    print(
        f"{report['panos']} panos, {report['hypotheses']} hypotheses "
        f"({report['verification_hypotheses_per_second']} /s verified, {report['verifier']}), "
        f"{report['verified_edges']} verified, components {report['components']}, "
        f"{sum(s['seconds'] for s in report['stages'].values()):.1f} s -> {args.out}"
    )
    for warning in report["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    return 0


def _layout(args: argparse.Namespace) -> int:
    from pipeline.files import atomic_write_bytes
    from pipeline.layout_model import document_bytes, predict_layouts
    from pipeline.tour import list_panos, tour_camera_height

    panos = list_panos(args.tour_dir)
    camera_height_m = tour_camera_height(args.tour_dir, args.camera_height_m)
    progress = StageProgress(enabled=not args.quiet)
    try:
        documents = predict_layouts(
            panos, camera_height_m, args.model, lambda fraction: progress("layout", fraction)
        )
    finally:
        progress.close()
    for pano_id, document in documents.items():
        atomic_write_bytes(args.out / f"{pano_id}.json", document_bytes(document))
        predictions = document["predictions"]
        if not predictions["room_found"]:
            print(f"warning: {pano_id}: no room found ({predictions['problem']})", file=sys.stderr)
    print(f"{len(documents)} layouts -> {args.out}")
    return 0


def _evaluate(args: argparse.Namespace) -> int:
    from pipeline.evaluate import evaluate_outputs, format_report

    report = evaluate_outputs(Path(args.out_dir), Path(args.gt), seed=args.seed)
    print(json.dumps(report.to_dict(), indent=1) if args.json else format_report(report))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="panoplan", description=__doc__)
    parser.add_argument("--version", action="version", version=f"panoplan {__version__}")
    commands = parser.add_subparsers(dest="command", required=True)

    fields = ReconstructOptions.model_fields
    rec = commands.add_parser("reconstruct", help="panoramas + layouts -> floorplan")
    rec.add_argument(
        "tour_dir", type=Path, help="tour directory: panos/ + zind_data.json or horizon_net/"
    )
    rec.add_argument("--out", type=Path, required=True, help="output directory")
    rec.add_argument(
        "--layouts", choices=LAYOUT_SOURCES, default="auto", help=fields["layouts"].description
    )
    rec.add_argument(
        "--zind-layout",
        choices=["layout_raw", "layout_visible", "layout_complete"],
        default="layout_raw",
        help=fields["zind_layout"].description,
    )
    rec.add_argument(
        "--verifier", choices=["oracle", "geometric", "onnx"], help=fields["verifier"].description
    )
    rec.add_argument("--model", help=fields["model"].description)
    rec.add_argument("--threshold", type=float, help=fields["threshold"].description)
    rec.add_argument(
        "--assembly",
        choices=["floor", "threshold"],
        default="floor",
        help=fields["assembly"].description,
    )
    rec.add_argument("--camera-height-m", type=float, help=fields["camera_height_m"].description)
    rec.add_argument(
        "--area-units", choices=["m2", "ft2"], default="m2", help=fields["area_units"].description
    )
    rec.add_argument(
        "--georef",
        metavar="LAT,LON[,HEADING_DEG]",
        help="geo-reference of the floor's origin (heading: compass bearing of its +y axis); "
        "also writes floorplan.wgs84.geojson",
    )
    rec.add_argument("--resume", action="store_true", help="continue at the first unfinished stage")
    rec.add_argument(
        "--decisions",
        type=Path,
        help="an alignments.json of this run (e.g. OUT/alignments.json once annotated) whose "
        "accept / reject decisions override the verifier; with --resume only the assembly, "
        "the pose graph, stitching and export run again",
    )
    rec.add_argument(
        "--jobs",
        type=int,
        help="processes verification may use (default: every core this process may run on)",
    )
    rec.add_argument("--quiet", action="store_true", help="no progress bars")
    rec.set_defaults(func=_reconstruct)

    lay = commands.add_parser(
        "layout", help="panoramas -> room layouts (HorizonNet format) by the layout model"
    )
    lay.add_argument("tour_dir", type=Path, help="tour directory with panos/*.jpg|png")
    lay.add_argument(
        "--out", type=Path, required=True, help="writes OUT/<pano stem>.json per panorama"
    )
    lay.add_argument(
        "--camera-height-m",
        type=float,
        help="camera height in meters (sets the metric scale); default: the tour's "
        f"zind_data.json calibration, else {DEFAULT_CAMERA_HEIGHT_M}",
    )
    lay.add_argument("--model", type=Path, help="layout model ONNX file (default: the shipped one)")
    lay.add_argument("--quiet", action="store_true", help="no progress bars")
    lay.set_defaults(func=_layout)

    ev = commands.add_parser("evaluate", help="score outputs against ZInD ground truth")
    ev.add_argument("out_dir", type=Path)
    ev.add_argument("--gt", required=True, type=Path, help="ZInD zind_data.json")
    ev.add_argument("--json", action="store_true", help="print JSON")
    ev.add_argument("--seed", type=int, default=0, help="RANSAC seed")
    ev.set_defaults(func=_evaluate)

    for module in ("pipeline.synth.cli", "api.serve"):
        try:
            __import__(module)
        except ImportError:
            continue  # that part is not installed (e.g. no service extras)
        sys.modules[module].add_parser(commands)
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except TourError as error:
        print(f"panoplan {args.command}: error: {error}", file=sys.stderr)
        return 2
    except ModelError as error:
        # the installation's fault, not the tour's: its own exit code
        print(f"panoplan {args.command}: installation error: {error}", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
