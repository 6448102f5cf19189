"""A job's saved stage results on disk beside the size of its input.

    python bench/state_size.py [--tour ../shared/benchmark/zind_sample/000] [--layouts horizon_net]

Runs ``panoplan reconstruct`` on the tour (default verifier) and prints the input's bytes
(panoramas and layout files), each stage result's bytes under ``OUT/.work`` and the ratio.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.options import ReconstructOptions  # noqa: E402
from pipeline.run import Workspace, reconstruct  # noqa: E402


def folder_bytes(folder: Path) -> int:
    return sum(p.stat().st_size for p in folder.rglob("*") if p.is_file())


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tour", type=Path, default=ROOT.parent / "shared/benchmark/zind_sample/000"
    )
    parser.add_argument("--layouts", default="horizon_net")
    args = parser.parse_args()
    inputs = [args.tour / "panos", args.tour / "zind_data.json", args.tour / "horizon_net"]
    given = sum(folder_bytes(p) if p.is_dir() else p.stat().st_size for p in inputs if p.exists())
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "out"
        reconstruct(args.tour, out, ReconstructOptions(layouts=args.layouts))
        work = Workspace(out).work_dir
        sizes = {p.name: p.stat().st_size for p in sorted(work.iterdir())}
    state = sum(sizes.values())
    print(f"tour {args.tour} (layouts {args.layouts})")
    for name, size in sizes.items():
        print(f"  {name:<20} {size / 1e6:9.3f} MB")
    print(f"input {given / 1e6:.1f} MB, stage results {state / 1e6:.1f} MB: "
          f"{state / given:.2f}x the input (target <= 3x)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
