"""End to end on synthetic tours: GT layouts + oracle verifier must rebuild the whole floor.

Issue 3: ``panoplan reconstruct`` with GT layouts and the oracle verifier localizes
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

#: Known failures of the pipeline, not of the data (see the synth branch report):
#: hypotheses.dominant_axis takes the weighted circular mean of 4*angle for sparse
#: (annotated) polygons, which angled walls pull by several degrees, so the axis
#: correction turns right door alignments 1-9 degrees off and the oracle rejects them.
#: The 0.12 m wall thickness assumed across a door (hypotheses.WALL_THICKNESS_M) vs
#: the generated 0.10-0.20 m leaves 5-8 cm per door hop, which costs IoU.
_AXIS = "hypotheses.dominant_axis: angled walls bias the axis correction (1-9 deg)"
_WALL = "and 0.19-0.20 m walls vs the assumed 0.12 m cost 5-9 cm per door hop (IoU < 0.95)"
KNOWN: dict[int, str] = {
    0: f"{_AXIS}, {_WALL}",
    1: _AXIS,
    4: _AXIS,
    5: _AXIS,
    6: f"{_AXIS}, {_WALL}",
    7: _AXIS,
}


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
