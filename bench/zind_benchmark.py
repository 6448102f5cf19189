"""Benchmark on ZInD's public sample tour: accuracy, time and memory of `panoplan reconstruct`.

Runs every configuration as its own `panoplan reconstruct` process (so wall time and peak
memory are the command's own), scores it with `panoplan evaluate`'s library, and prints a
table beside the targets and the SALVe paper's figures.

    python bench/zind_benchmark.py [--tour ../shared/benchmark/zind_sample/000] [--out bench/out/zind]

ZInD data is for evaluation only (see ../shared/benchmark/README.md); it is read in place.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pipeline.evaluate import evaluate_outputs  # noqa: E402

DEFAULT_TOUR = ROOT.parent / "shared" / "benchmark" / "zind_sample" / "000"

#: name -> (layouts, verifier, targets: localized %, median rot deg, median trans m, IoU)
CONFIGS = {
    "gt+oracle": ("gt", "oracle", (95.0, 0.1, 0.07, 0.93)),
    "horizon_net+oracle": ("horizon_net", "oracle", (95.0, 0.6, 0.09, 0.90)),
    "gt+geometric": ("gt", "geometric", None),
    "horizon_net+geometric": ("horizon_net", "geometric", None),
    # The learned verifier's targets: localization and IoU only.
    "gt+onnx": ("gt", "onnx", (80.0, None, None, 0.75)),
    "horizon_net+onnx": ("horizon_net", "onnx", (57.0, None, None, 0.45)),
    # Photos only: the tour's panos/ alone (no layouts, no calibration), the layout model.
    "photos+onnx": ("model", "onnx", (50.0, None, None, 0.40)),
}
SALVE_OWN_CODE = {  # SALVe's own code on this tour with the same oracle
    "gt+oracle": "31/32, 0.06 deg, 0.061 m, IoU 0.936",
    "horizon_net+oracle": "32/32, 0.59 deg, 0.081 m, IoU 0.914",
}
PAPER = {  # ZInD test split means / medians (../shared/benchmark/README.md)
    "gt": "paper GT W/D/O+layout: loc 88.6/93.4 %, rot 5.02/0.21 deg, trans 0.98/0.22 m, IoU 0.78/0.86",
    "horizon_net": "paper predicted: loc 60.7/57.1 %, rot 3.73/0.17 deg, trans 0.80/0.25 m, IoU 0.49/0.45",
}
PAPER["model"] = PAPER["horizon_net"]


def photos_only(tour: Path, folder: Path) -> Path:
    """A tour directory holding the tour's panos/ alone (linked), as a capture app sends it."""
    photos = folder / "photos_only_tour"
    (photos / "panos").mkdir(parents=True, exist_ok=True)
    for path in sorted((tour / "panos").iterdir()):
        link = photos / "panos" / path.name
        if not link.exists():
            link.symlink_to(path.resolve())
    return photos


def run_reconstruct(tour: Path, out: Path, layouts: str, verifier: str, extra: list[str]) -> dict:
    command = [
        sys.executable, "-m", "pipeline.cli", "reconstruct", str(tour), "--out", str(out),
        "--layouts", layouts, "--verifier", verifier, "--quiet", *extra,
    ]  # fmt: skip
    start = time.perf_counter()
    process = subprocess.Popen(command, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(process.pid, 0)
    wall = time.perf_counter() - start
    stdout, stderr = process.stdout.read().decode(), process.stderr.read().decode()
    if os.waitstatus_to_exitcode(status) != 0:
        raise SystemExit(f"reconstruct failed ({' '.join(command)}):\n{stdout}\n{stderr}")
    return {"wall_s": wall, "peak_rss_mb": usage.ru_maxrss / 1024.0, "stdout": stdout.strip()}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tour", type=Path, default=DEFAULT_TOUR)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "zind")
    parser.add_argument(
        "--only", nargs="*", choices=list(CONFIGS), help="run only these configurations"
    )
    parser.add_argument(
        "--model", type=Path, help="verifier model for the onnx configurations (default: shipped)"
    )
    args = parser.parse_args()
    if not (args.tour / "zind_data.json").is_file():
        print(
            f"ZInD sample tour not found at {args.tour} (expected zind_data.json): nothing to benchmark"
        )
        return 1
    results = {}
    for name, (layouts, verifier, targets) in CONFIGS.items():
        if args.only and name not in args.only:
            continue
        out = args.out / name
        extra = ["--model", str(args.model)] if verifier == "onnx" and args.model else []
        tour = photos_only(args.tour, args.out) if layouts == "model" else args.tour
        run = run_reconstruct(tour, out, layouts, verifier, extra)
        report = json.loads((out / "report.json").read_text())
        evaluation = evaluate_outputs(out, args.tour / "zind_data.json").to_dict()
        poses, floorplan = evaluation["poses"], evaluation["floorplan"]
        verifier_all = evaluation["verifier"]["overall"]
        row = {
            "localized_pct": poses["localized_percent"],
            "rotation_deg": (poses["rotation_error_deg_mean"], poses["rotation_error_deg_median"]),
            "translation_m": (
                poses["translation_error_m_mean"],
                poses["translation_error_m_median"],
            ),
            "iou": floorplan["iou"],
            "hypotheses": report["hypotheses"],
            "hypotheses_per_s": report["verification_hypotheses_per_second"],
            "verifier_precision": verifier_all["precision"],
            "verifier_recall": verifier_all["recall"],
            "wall_s": run["wall_s"],
            "peak_rss_mb": run["peak_rss_mb"],
            "stages": {k: v["seconds"] for k, v in report["stages"].items()},
        }
        # throughput as hypotheses over the seconds of rendering the views and scoring them
        bev_verify_s = row["stages"]["bev"] + row["stages"]["verify"]
        row["hypotheses_per_bev_verify_s"] = round(row["hypotheses"] / bev_verify_s, 1)
        results[name] = row
        print(f"\n== {name}  ({run['stdout']})")
        print(
            f"localized {row['localized_pct']:.1f} %  rotation mean/median "
            f"{row['rotation_deg'][0]:.3f}/{row['rotation_deg'][1]:.3f} deg  translation mean/median "
            f"{row['translation_m'][0]:.3f}/{row['translation_m'][1]:.3f} m  IoU {row['iou']:.3f}"
        )
        print(
            f"hypotheses {row['hypotheses']}, verified at {row['hypotheses_per_s']} hypotheses/s "
            f"({row['hypotheses_per_bev_verify_s']} /s over bev + verify), "
            f"verifier precision {row['verifier_precision']} recall {row['verifier_recall']}"
        )
        print(
            f"wall {row['wall_s']:.1f} s, peak memory {row['peak_rss_mb']:.0f} MB, stages (s): {row['stages']}"
        )
        if targets:
            loc, rot, trans, iou = targets
            checks = [("localized", row["localized_pct"] >= loc, f">= {loc} %")]
            if rot is not None:
                checks.append(("median rotation", row["rotation_deg"][1] <= rot, f"<= {rot} deg"))
                checks.append(
                    ("median translation", row["translation_m"][1] <= trans, f"<= {trans} m")
                )
            checks.append(("IoU", row["iou"] >= iou, f">= {iou}"))
            verdicts = ", ".join(f"{n} {t} {'MET' if ok else 'MISSED'}" for n, ok, t in checks)
            print(f"targets: {verdicts}")
            if name in SALVE_OWN_CODE:
                print(f"SALVe's own code: {SALVE_OWN_CODE[name]}")
        print(PAPER[layouts])
        if layouts == "model":
            ok = row["wall_s"] <= 30 and row["stages"]["layout"] <= 16
            print(
                f"speed targets (layout stage <= 16 s, whole run <= 30 s): "
                f"{'MET' if ok else 'MISSED'}"
            )
        if verifier == "geometric":
            ok = row["wall_s"] <= 60 and row["peak_rss_mb"] <= 2048
            print(f"speed target (<= 60 s wall, <= 2 GB peak): {'MET' if ok else 'MISSED'}")
    (args.out).mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps(results, indent=1))
    print(f"\nwrote {args.out / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
