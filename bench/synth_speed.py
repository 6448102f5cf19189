"""Speed of ``panoplan synth`` on one core: seconds per 1024x512 pano and per tour.

    python bench/synth_speed.py [--out bench/out/synth_speed]

Targets: <= 2 s per pano, a 10-room 20-pano tour in <= 60 s, and
100-pano floors possible.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipeline.synth.generate import SynthOptions, generate_tour  # noqa: E402

CASES = [
    ("10 rooms, 2 panos each", SynthOptions(seed=101, rooms=10, panos_per_room=(2, 2))),
    (
        "10 rooms, furnished",
        SynthOptions(seed=102, rooms=10, panos_per_room=(2, 2), furnished=True),
    ),
    ("20 rooms, 1-3 panos", SynthOptions(seed=103, rooms=20)),
    ("40 rooms, 2-3 panos (~100)", SynthOptions(seed=104, rooms=40, panos_per_room=(2, 3))),
]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="only the first case")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    for name, options in CASES[: 1 if args.quick else None]:
        with tempfile.TemporaryDirectory() as tmp:
            start = time.perf_counter()
            result = generate_tour(Path(tmp) / "tour", options)
            total = time.perf_counter() - start
        per = np.array(result.render_seconds)
        print(
            f"{name:<28} {len(result.home.rooms):3d} rooms {len(per):4d} panos  "
            f"per pano mean {per.mean():.2f} s max {per.max():.2f} s  tour {total:.1f} s"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
