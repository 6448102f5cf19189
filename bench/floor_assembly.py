"""Whole-floor assembly on ZInD-sized synthetic floors: IoU, localization, time per setting.

    python bench/floor_assembly.py [--split val|test] [--tours 20] [--start 0]
        [--layouts gt horizon_net]
        [--assembly floor threshold] [--settings '{"door_penalty": 1.0}'] [--model FILE --tag T]
        [--out bench/out/floors]

The floors are ``panoplan synth --zind-like`` homes (15-26 rooms, 23-38 panos, closets and
pantries down to 0.8 m², hallways, twin rooms, one door width), furnished or not and with
calibrated layout noise (level 1) for the HorizonNet-format layouts, all drawn from the seed. Validation floors
(seeds VAL_FIRST_SEED...) choose the assembly's settings; test floors (TEST_FIRST_SEED...)
are held out for the figures. Neither range is used for training. Each floor runs with the
shipped verifier (onnx) once up to the ``verify`` stage (cached in OUT); the ``assemble``
stage and those after it run for each ``--assembly`` mode (and ``--settings``, a JSON object
of ``pipeline.assemble.AssembleSettings`` fields), and are scored by ``panoplan evaluate``'s
library.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from dataclasses import asdict, replace
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "2")

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from pipeline.assemble import AssembleSettings  # noqa: E402
from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.options import ReconstructOptions  # noqa: E402
from pipeline.run import STAGES, Workspace, reconstruct, run_stage  # noqa: E402
from pipeline.synth.generate import SynthOptions, generate_tour, zind_like  # noqa: E402

VAL_FIRST_SEED = 700000
TEST_FIRST_SEED = 710000
FURNISHED_SHARE = 0.6


def floor_options(seed: int) -> SynthOptions:
    rng = np.random.default_rng([seed, 77])
    furnished = bool(rng.random() < FURNISHED_SHARE)
    return zind_like(SynthOptions(seed=seed, furnished=furnished, layout_noise=1.0))


def evaluate_mode(
    tour: Path, base: Path, out: Path, options: ReconstructOptions, settings: AssembleSettings
) -> dict:
    """The stages from ``assemble`` on, from ``base``'s cached earlier stages."""
    workspace = Workspace.branch(Workspace(base), out, "assemble")
    workspace.save("options", options)  # as reconstruct does: bench/annotator_loop.py reads them
    seconds = {}
    for stage in STAGES[STAGES.index("assemble") :]:
        seconds[stage] = run_stage(
            stage, tour, workspace, options, assemble_settings=settings
        ).seconds
    report = evaluate_outputs(out, tour / "zind_data.json")
    return {
        "localized_pct": report.poses.localized_percent,
        "rotation_deg_mean": report.poses.rotation_error_deg_mean,
        "iou": report.floorplan.iou,
        "assemble_s": round(seconds["assemble"], 3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=["val", "test"], default="val")
    parser.add_argument("--tours", type=int, default=20)
    parser.add_argument("--start", type=int, default=0, help="skip the split's first START floors")
    parser.add_argument("--layouts", nargs="+", default=["gt", "horizon_net"])
    parser.add_argument("--assembly", nargs="+", default=["floor", "threshold"])
    parser.add_argument("--settings", type=json.loads, default={})
    parser.add_argument("--model", help="verifier model file (default: the shipped one)")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "floors")
    parser.add_argument(
        "--tag",
        default="",
        help="names this run's outputs, so that runs of other settings (or, with --model, of"
        " another verifier) can share OUT",
    )
    args = parser.parse_args()
    settings = replace(AssembleSettings(), **args.settings)
    first = (VAL_FIRST_SEED if args.split == "val" else TEST_FIRST_SEED) + args.start
    rows = []
    for seed in range(first, first + args.tours):
        tour = args.out / f"tour_{seed}"
        if not (tour / "zind_data.json").is_file():
            generate_tour(tour, floor_options(seed))
        for layouts in args.layouts:
            base = args.out / f"run_{seed}_{layouts}{args.tag if args.model else ''}"
            options = ReconstructOptions(layouts=layouts, verifier="onnx", model=args.model)
            if not Workspace(base).done("verify"):
                reconstruct(tour, base, options)
            for assembly in args.assembly:
                mode = options.model_copy(update={"assembly": assembly})
                out = args.out / f"eval_{seed}_{layouts}_{assembly}{args.tag}"
                row = {"seed": seed, "layouts": layouts, "assembly": assembly}
                row |= evaluate_mode(tour, base, out, mode, settings)
                rows.append(row)
                print(json.dumps(row), flush=True)
    print(f"\n{args.split} floors {first}-{first + args.tours - 1}, settings {asdict(settings)}")
    for layouts in args.layouts:
        for assembly in args.assembly:
            part = [r for r in rows if (r["layouts"], r["assembly"]) == (layouts, assembly)]
            iou = np.array([r["iou"] for r in part])
            print(
                f"{layouts:12s} {assembly:10s} IoU median {np.median(iou):.3f} mean {iou.mean():.3f}"
                f"  localized median {np.median([r['localized_pct'] for r in part]):.1f} %"
                f"  rotation mean {np.mean([r['rotation_deg_mean'] for r in part]):.2f} deg"
                f"  assemble max {max(r['assemble_s'] for r in part):.2f} s"
            )
    args.out.mkdir(parents=True, exist_ok=True)
    name = f"results_{args.split}{f'_from{args.start}' if args.start else ''}{args.tag}.json"
    (args.out / name).write_text(json.dumps(rows, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
