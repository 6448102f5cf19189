"""Synthetic tours: procedural homes rendered as 360-degree panoramas, with exact ground truth.

``panoplan synth`` (``cli``) -> ``generate.generate_tour``:

* ``home``: the floor (rooms, walls with thickness, doors, openings, windows, panos);
* ``scene``: the home as vertical segments and regions for the ray caster;
* ``render``: vectorised ray casting, materials, lights, camera effects, label images;
* ``writer``: ZInD ``zind_data.json`` and HorizonNet ``horizon_net/<stem>.json``;
* ``noise``: HorizonNet-like layout errors (``--layout-noise``), calibrated by
  ``bench/calibrate_noise.py`` with ``metrics``;
* ``project``: a layout projected into the image (boundary, corners, W/D/O extents);
* ``preview``: the contact sheet.

Same seed and options, same bytes.
"""

from pipeline.synth.generate import SynthOptions, SynthResult, generate_tour

__all__ = ["SynthOptions", "SynthResult", "generate_tour"]
