"""The workbench's first page for a job with thousands of alignments: how long until the
floorplan and the first alignments show, in Debian's Chromium (Playwright), against the
embedded default (`panoplan serve`) on loopback. Also saves a screenshot of each view.

    python bench/workbench_load.py [--tour ../shared/benchmark/zind_sample/000 | --synthetic SEED]
        [--loads 5] [--out bench/out/workbench] [--screenshots docs]

The tour (panos + zind_data.json) is uploaded once with GT layouts and the default
verifier; each load is a fresh page (no cache) from navigation to the floorplan SVG, the
first alignment row on screen, and to its BEV preview (the first preview after the worker
ran reads the job's BEV views from disk).
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
from embedded_serve import start_serve, stop_serve, tour_files  # noqa: E402

CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--tour", type=Path, default=ROOT.parent / "shared/benchmark/zind_sample/000"
    )
    parser.add_argument("--loads", type=int, default=5)
    parser.add_argument("--out", type=Path, default=ROOT / "bench" / "out" / "workbench")
    parser.add_argument(
        "--synthetic",
        type=int,
        metavar="SEED",
        help="instead of --tour, a ZInD-sized synthetic floor (panoplan synth --zind-like)",
    )
    parser.add_argument("--screenshots", type=Path, help="also save workbench_*.png here")
    args = parser.parse_args()
    from playwright.sync_api import sync_playwright

    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as scratch:
        if args.synthetic is not None:
            args.tour = Path(scratch) / "tour"
            subprocess.run(
                [sys.executable, "-m", "pipeline.cli", "synth", "--seed", str(args.synthetic),
                 "--zind-like", "--layout-noise", "0", "--out", str(args.tour)],
                cwd=ROOT, check=True, capture_output=True,
            )  # fmt: skip
        serve, base = start_serve(Path(scratch) / "data", args.out / "serve.log")
        try:
            with httpx.Client(base_url=base, timeout=120) as client:
                answer = client.post(
                    "/v1/jobs",
                    files=tour_files(args.tour),
                    data={"options": json.dumps({"layouts": "gt"})},
                )
                answer.raise_for_status()
                job_id = answer.json()["id"]
                while (job := client.get(f"/v1/jobs/{job_id}").json())["state"] not in (
                    "succeeded", "failed", "cancelled",
                ):  # fmt: skip
                    time.sleep(1.0)
                if job["state"] != "succeeded":
                    print(json.dumps(job, indent=1))
                    return 1
                total = client.get(f"/v1/jobs/{job_id}/alignments", params={"limit": 1}).json()[
                    "total"
                ]
            seconds, shown = [], []
            with sync_playwright() as playwright:
                browser = playwright.chromium.launch(
                    executable_path=CHROMIUM, args=["--no-sandbox"]
                )
                for load in range(args.loads):
                    context = browser.new_context(viewport={"width": 1400, "height": 1000})
                    page = context.new_page()
                    start = time.perf_counter()
                    page.goto(f"{base}/ui/#/jobs/{job_id}")
                    page.locator("#plan svg").wait_for()
                    page.locator("#alignments li").first.wait_for()
                    shown.append(time.perf_counter() - start)
                    page.wait_for_function("document.getElementById('preview').naturalWidth > 0")
                    seconds.append(time.perf_counter() - start)
                    if load == 0 and args.screenshots:
                        args.screenshots.mkdir(parents=True, exist_ok=True)
                        page.wait_for_function(
                            "document.getElementById('thumb-b').naturalWidth > 0"
                        )
                        page.screenshot(path=str(args.screenshots / "workbench_review.png"))
                        page.goto(f"{base}/ui/#/")
                        page.locator(f"tr[data-job='{job_id}']").wait_for()
                        page.screenshot(path=str(args.screenshots / "workbench_jobs.png"))
                    context.close()
                browser.close()
        finally:
            stop_serve(serve)
    result = {
        "alignments": total,
        "loads": len(seconds),
        "plan_and_list_s_median": round(statistics.median(shown), 3),
        "plan_and_list_s_max": round(max(shown), 3),
        "first_page_s_median": round(statistics.median(seconds), 3),
        "first_page_s_max": round(max(seconds), 3),
        "first_page_s": [round(s, 3) for s in seconds],
    }
    print(json.dumps(result, indent=1))
    (args.out / "workbench_load.json").write_text(json.dumps(result, indent=1) + "\n")
    verdict = "MET" if result["first_page_s_max"] <= 1.0 else "MISSED"
    print(f"target: first page (plan, list and first preview) <= 1 s for {total} alignments, "
          f"every load: {verdict}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
