"""The benchmark tour's drawings beside ZInD's own: our floorplan.png with oracle labels and
with the default verifier, next to ``floor_plans/floor_01.png``, and how close the drawn
walls run to the axes.

    python bench/zind_drawings.py [--tour ../shared/benchmark/zind_sample/000]
        [--out bench/out/zind_drawings]

Writes OUT/side_by_side.png (kept out of git: it shows ZInD's drawing) and prints, per run,
the rotation left between the drawn walls' length-weighted dominant direction and the axes,
the length-weighted mean deviation of every wall from its nearest axis, and the share of
wall length within 2 degrees of an axis.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
from shapely.geometry import shape

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from pipeline import drawing  # noqa: E402

RUNS = {
    "gt+oracle": ["--layouts", "gt", "--verifier", "oracle"],
    "gt+default": ["--layouts", "gt"],
    "horizon_net+default": ["--layouts", "horizon_net"],
}


def wall_figures(out_dir: Path) -> dict:
    features = json.loads((out_dir / "floorplan.geojson").read_text())["features"]
    shapes = [drawing.drawn_room_shape(shape(f["geometry"]))
              for f in features if f["properties"]["kind"] == "room"]  # fmt: skip
    angles, lengths = drawing.wall_directions(shapes)
    deviation = np.rad2deg(np.abs((angles + np.pi / 4) % (np.pi / 2) - np.pi / 4))
    return {
        "dominant_direction_off_axis_deg": round(abs(np.rad2deg(drawing.axis_rotation(shapes))), 3),
        "mean_wall_deviation_deg": round(drawing.axis_deviation_deg(shapes), 2),
        "wall_length_within_2deg": round(float(lengths[deviation <= 2].sum() / lengths.sum()), 3),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tour", type=Path, default=ROOT.parent / "shared/benchmark/zind_sample/000"
    )
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "zind_drawings")
    args = parser.parse_args()
    zind = args.tour / "floor_plans" / "floor_01.png"
    if not zind.is_file():
        print(f"{zind}: missing; the benchmark tour is not here", file=sys.stderr)
        return 2
    figures = {}
    images = []
    for name, flags in RUNS.items():
        out = args.out / name
        subprocess.run([sys.executable, "-m", "pipeline.cli", "reconstruct", str(args.tour),
                        "--out", str(out), "--quiet", *flags], check=True, cwd=ROOT)  # fmt: skip
        figures[name] = wall_figures(out)
        image = cv2.imread(str(out / "floorplan.png"))
        cv2.putText(image, name, (20, image.shape[0] - 12), cv2.FONT_HERSHEY_SIMPLEX, 1.0,
                    (0, 0, 200), 2, cv2.LINE_AA)  # fmt: skip
        images.append(image)
    images.append(cv2.imread(str(zind)))
    height = 1200
    row = [cv2.resize(im, (round(im.shape[1] * height / im.shape[0]), height), interpolation=cv2.INTER_AREA)
           for im in images]  # fmt: skip
    cv2.imwrite(str(args.out / "side_by_side.png"), np.concatenate(row, axis=1))
    print(json.dumps(figures, indent=1))
    for name, values in figures.items():
        verdict = "MET" if values["dominant_direction_off_axis_deg"] <= 2 else "MISSED"
        print(f"{name}: drawn walls' dominant direction {values['dominant_direction_off_axis_deg']} deg "
              f"off the axes (target <= 2): {verdict}")  # fmt: skip
    (args.out / "figures.json").write_text(json.dumps(figures, indent=1) + "\n")
    print(f"side by side: {args.out / 'side_by_side.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
