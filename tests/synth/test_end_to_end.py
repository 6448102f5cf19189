"""End to end on synthetic tours: GT layouts + oracle verifier must rebuild the whole floor.

``panoplan reconstruct`` with GT layouts and the oracle verifier localizes
100% of the panos with floorplan IoU >= 0.99, on tours of several seeds (their walls are
0.10-0.20 m thick: the pose graph measures each home's own, ``pipeline.walls``).
"""

from __future__ import annotations

import pytest

from pipeline.evaluate import evaluate_outputs
from pipeline.options import ReconstructOptions
from pipeline.run import reconstruct
from pipeline.synth.generate import SynthOptions, generate_tour

# (seed, rooms). Seeds are fixed, not picked: a failing one is a finding.
CASES = [(0, 4), (1, 5), (2, 6), (3, 7), (4, 8), (5, 9), (6, 5), (7, 6)]


@pytest.mark.parametrize("seed,rooms", CASES)
def test_gt_layouts_and_oracle_rebuild_the_floor(tmp_path, seed, rooms):
    tour = tmp_path / "tour"
    # 512x256 is the smallest size the loader takes; the oracle run needs no pixels
    generate_tour(tour, SynthOptions(seed=seed, rooms=rooms, width=512, height=256))
    out = tmp_path / "out"
    reconstruct(tour, out, ReconstructOptions(layouts="gt", verifier="oracle"))
    report = evaluate_outputs(out, tour / "zind_data.json")
    assert report.poses.localized_percent == 100.0, report.poses.component_sizes
    assert report.floorplan.iou >= 0.99
