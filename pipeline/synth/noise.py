"""Layout noise: realistic HorizonNet-like errors on top of the exact ground truth."""

from __future__ import annotations

import numpy as np

from pipeline.synth import writer
from pipeline.synth.home import Home


def noisy_prediction(
    truth: writer.PanoTruth, home: Home, level: float, rng: np.random.Generator
) -> writer.Prediction:
    raise NotImplementedError("layout noise is not implemented yet")
