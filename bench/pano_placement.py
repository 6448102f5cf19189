"""Where each kind of pano ends up on the ZInD-sized floors: in place, misplaced or apart.

    python bench/pano_placement.py [--split val|test] [--tours 20] [--layouts gt] [--tag T]
        [--out bench/out/floors]

Reads the outputs ``bench/floor_assembly.py`` wrote (``eval_<seed>_<layouts>_floor<T>``) and
sorts every pano by its room (a closet photographed from its door, another closet, any
other room) and by where the run put it: in place (in the largest group, within 0.5 m and
5 deg of the truth), misplaced (in the largest group, farther off) or apart (outside it).
"""

from __future__ import annotations

import argparse
import sys
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from floor_assembly import TEST_FIRST_SEED, VAL_FIRST_SEED, floor_options  # noqa: E402

from pipeline.evaluate import evaluate_outputs  # noqa: E402
from pipeline.synth.home import generate_home  # noqa: E402

KINDS = ("closet from its door", "other closet", "other room")
STATES = ("in place", "misplaced", "apart")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", choices=["val", "test"], default="val")
    parser.add_argument("--tours", type=int, default=20)
    parser.add_argument("--layouts", default="gt")
    parser.add_argument("--tag", default="", help="the floor_assembly.py run's --tag")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "floors")
    args = parser.parse_args()
    first = VAL_FIRST_SEED if args.split == "val" else TEST_FIRST_SEED
    counts: Counter[tuple[str, str]] = Counter()
    for seed in range(first, first + args.tours):
        home = generate_home(seed, floor_options(seed).home_options())
        run = args.out / f"eval_{seed}_{args.layouts}_floor{args.tag}"
        report = evaluate_outputs(run, args.out / f"tour_{seed}" / "zind_data.json")
        placed = {p.pano_id: p for p in report.poses.per_pano}
        for spec in home.panos:
            closet = home.rooms[spec.room].label == "closet"
            kind = KINDS[0] if spec.doorway is not None else KINDS[1] if closet else KINDS[2]
            pano = placed.get(spec.stem)
            if pano is None:
                state = "apart"
            elif pano.translation_error_m < 0.5 and pano.rotation_error_deg < 5.0:
                state = "in place"
            else:
                state = "misplaced"
            counts[kind, state] += 1
    print(
        f"{args.split} floors {first}-{first + args.tours - 1}, {args.layouts} layouts {args.tag}"
    )
    for kind in KINDS:
        n = sum(counts[kind, state] for state in STATES)
        shares = ", ".join(
            f"{state} {counts[kind, state]} ({100 * counts[kind, state] / max(n, 1):.0f} %)"
            for state in STATES
        )
        print(f"  {kind:21s} {n:5d} panos: {shares}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
