"""Scaling of the reconstruction with the number of panos, on synthetic floors.

For floors of 10, 20, 40 and 80 panos (``panoplan synth``, two panos per room) it
runs ``reconstruct`` once per size in a fresh process and records the hypotheses
count, the wall time of every stage and the peak memory (max RSS); then it fits
the growth exponent b of each stage (time ~ n^b, least squares in log-log) and
writes ``table.md``, ``scaling.json`` and ``scaling.png`` (log-log) to the output.

    python bench/scaling.py [--sizes 10 20 40 80] [--verifier geometric] [--out bench/out/scaling]
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.run import STAGES  # noqa: E402


def generate(n: int, layouts: str, seed: int, size: tuple[int, int], tour: Path) -> dict:
    import cv2

    from pipeline.synth.generate import SynthOptions, generate_tour

    cv2.setNumThreads(1)
    options = SynthOptions(
        seed=seed,
        rooms=max(2, n // 2),
        panos_per_room=(2, 2),
        width=size[0],
        height=size[1],
        layout_noise=1.0 if layouts == "horizon_net" else 0.0,
    )
    generated = generate_tour(tour, options)
    return {"panos": len(generated.truths), "rooms": len(generated.home.rooms)}


def worker(tour: Path, verifier: str, layouts: str) -> dict:
    """Reconstruct one floor in this fresh process, so that max RSS is the reconstruction's."""
    from pipeline.options import ReconstructOptions
    from pipeline.run import reconstruct

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        report = reconstruct(
            tour, Path(tmp) / "out", ReconstructOptions(layouts=layouts, verifier=verifier)
        )
        total = time.perf_counter() - start
    return {
        "hypotheses": report["hypotheses"],
        "stages_s": {s: report["stages"][s]["seconds"] for s in STAGES if s in report["stages"]},
        "total_s": total,
        "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
        "components": report.get("components"),
    }


def fit_exponent(n: np.ndarray, y: np.ndarray) -> float | None:
    ok = (y > 0) & np.isfinite(y)
    if ok.sum() < 2:
        return None
    slope, _ = np.polyfit(np.log(n[ok]), np.log(y[ok]), 1)
    return float(slope)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[10, 20, 40, 80])
    parser.add_argument("--verifier", default="geometric", choices=["oracle", "geometric", "onnx"])
    parser.add_argument("--layouts", default="gt", choices=["gt", "horizon_net"])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--size", default="1024x512")
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "scaling")
    parser.add_argument("--worker", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    size = tuple(int(x) for x in args.size.split("x"))
    if args.worker is not None:
        print(json.dumps(worker(args.worker, args.verifier, args.layouts)))
        return 0

    rows = []
    scratch = tempfile.TemporaryDirectory()
    for n in args.sizes:
        tour = Path(scratch.name) / f"tour_{n}"
        row = generate(n, args.layouts, args.seed, size, tour)
        command = [sys.executable, __file__, "--worker", str(tour), "--verifier", args.verifier]
        command += ["--layouts", args.layouts]
        done = subprocess.run(command, capture_output=True, text=True, check=False)
        if done.returncode != 0:
            print(f"n={n}: failed\n{done.stderr[-2000:]}", file=sys.stderr)
            return 1
        row.update(json.loads(done.stdout.strip().splitlines()[-1]))
        rows.append(row)
        stages = " ".join(f"{s} {row['stages_s'].get(s, 0):.2f}" for s in STAGES)
        print(
            f"n={row['panos']:3d} rooms {row['rooms']:3d} hypotheses {row['hypotheses']:7d} "
            f"total {row['total_s']:.2f} s peak {row['peak_rss_mb']:.0f} MB | {stages}",
            flush=True,
        )

    n = np.array([r["panos"] for r in rows], dtype=np.float64)
    series = {s: np.array([r["stages_s"].get(s, 0.0) for r in rows]) for s in STAGES}
    series["total"] = np.array([r["total_s"] for r in rows])
    hyps = np.array([r["hypotheses"] for r in rows], dtype=np.float64)
    memory = np.array([r["peak_rss_mb"] for r in rows])
    exponents = {name: fit_exponent(n, y) for name, y in series.items()}
    exponents["hypotheses"] = fit_exponent(n, hyps)
    exponents["peak_rss_mb"] = fit_exponent(n, memory)

    args.out.mkdir(parents=True, exist_ok=True)
    header = (
        "| n panos | hypotheses | "
        + " | ".join(f"{s} s" for s in (*STAGES, "total"))
        + " | peak MB |"
    )
    lines = [
        f"Scaling ({args.verifier} verifier, {args.layouts} layouts, synthetic floors, seed {args.seed})",
        "",
        header,
        "|" + "---|" * (len(STAGES) + 4),
    ]
    for k, r in enumerate(rows):
        cells = [f"{series[s][k]:.3f}" for s in (*STAGES, "total")]
        lines.append(
            f"| {r['panos']} | {r['hypotheses']} | " + " | ".join(cells) + f" | {memory[k]:.0f} |"
        )
    fmt = {k: ("-" if v is None else f"{v:.2f}") for k, v in exponents.items()}
    lines.append(
        "| exponent b | "
        + fmt["hypotheses"]
        + " | "
        + " | ".join(fmt[s] for s in (*STAGES, "total"))
        + f" | {fmt['peak_rss_mb']} |"
    )
    table = "\n".join(lines) + "\n"
    (args.out / "table.md").write_text(table)
    (args.out / "scaling.json").write_text(
        json.dumps({"rows": rows, "exponents": exponents}, indent=1)
    )
    print(table)
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        print("matplotlib is not installed (pip install .[bench]); no plot written")
        return 0
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
    for name, y in series.items():
        if np.all(y > 0):
            axes[0].loglog(n, y, "o-", label=f"{name} (b={fmt[name]})")
    axes[0].set_xlabel("panos")
    axes[0].set_ylabel("seconds")
    axes[0].legend(fontsize=7)
    axes[0].grid(True, which="both", alpha=0.3)
    axes[1].loglog(n, hyps, "o-", label=f"hypotheses (b={fmt['hypotheses']})")
    axes[1].loglog(n, memory, "s-", label=f"peak RSS MB (b={fmt['peak_rss_mb']})")
    axes[1].set_xlabel("panos")
    axes[1].legend(fontsize=7)
    axes[1].grid(True, which="both", alpha=0.3)
    fig.suptitle(f"panoplan reconstruct scaling ({args.verifier} verifier)")
    fig.tight_layout()
    fig.savefig(args.out / "scaling.png", dpi=110)
    scratch.cleanup()
    print(f"wrote {args.out / 'table.md'}, scaling.json, scaling.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
