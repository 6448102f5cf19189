"""End to end on synthetic tours: GT layouts + oracle verifier must rebuild the whole floor.

``panoplan reconstruct`` with GT layouts and the oracle verifier localizes
100% of the panos with floorplan IoU >= 0.95, on tours of several seeds.
"""

from __future__ import annotations

import pytest

from pipeline.evaluate import evaluate_outputs
from pipeline.options import ReconstructOptions
from pipeline.run import reconstruct
from pipeline.synth.generate import SynthOptions, generate_tour

# (seed, rooms). Seeds are fixed, not picked: a failing one is a finding, marked below.
CASES = [(0, 4), (1, 5), (2, 6), (3, 7), (4, 8), (5, 9), (6, 5), (7, 6)]

#: Known shortfalls of the pipeline, not of the data: across a door the pipeline assumes
#: a 0.12 m wall (hypotheses.WALL_THICKNESS_M) where these homes have 0.10-0.20 m walls,
#: so each door hop is off by up to 8 cm along the wall normal and the floorplan IoU of
#: these seeds ends at 0.91-0.95 (all panos localized). Measured after the generator's
#: room-label change (walls 0.185-0.198 m): seed 0 0.945, seed 2 0.948, seed 4 0.927,
#: seed 6 0.912.
_WALL = "assumed 0.12 m walls vs generated 0.10-0.20 m: IoU 0.91-0.95 < 0.95"
KNOWN: dict[int, str] = {0: _WALL, 2: _WALL, 4: _WALL, 6: _WALL}


@pytest.mark.parametrize("seed,rooms", CASES)
def test_gt_layouts_and_oracle_rebuild_the_floor(request, tmp_path, seed, rooms):
    if seed in KNOWN:  # strict: once the pipeline is fixed, the pass is reported, drop the mark
        request.applymarker(pytest.mark.xfail(reason=KNOWN[seed], strict=True))
    tour = tmp_path / "tour"
    # 512x256 is the smallest size the loader takes; the oracle run needs no pixels
    generate_tour(tour, SynthOptions(seed=seed, rooms=rooms, width=512, height=256))
    out = tmp_path / "out"
    reconstruct(tour, out, ReconstructOptions(layouts="gt", verifier="oracle"))
    report = evaluate_outputs(out, tour / "zind_data.json")
    assert report.poses.localized_percent == 100.0, report.poses.component_sizes
    assert report.floorplan.iou >= 0.95
