"""Layout training helpers that need torch (the optional training extra; skipped without it)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("onnx")

from pipeline.files import file_sha256  # noqa: E402
from pipeline.training.layout_model import build  # noqa: E402
from pipeline.training.layout_train import load_onnx_weights  # noqa: E402

MODEL = {"widths": [8, 12, 16], "column_channels": 16, "column_blocks": 2}
HEIGHT, WIDTH = 32, 64


def _trained_looking_network(seed: int) -> torch.nn.Module:
    """A network whose batch norms hold statistics and affine terms of their own."""
    torch.manual_seed(seed)
    model = build(MODEL, HEIGHT)
    with torch.no_grad():
        for module in model.modules():
            if isinstance(module, torch.nn.modules.batchnorm._BatchNorm):
                module.weight.uniform_(0.5, 1.5)
                module.bias.uniform_(-0.3, 0.3)
                module.running_mean.uniform_(-0.2, 0.2)
                module.running_var.uniform_(0.5, 2.0)
    return model.eval()


def test_a_network_started_from_its_onnx_export_computes_what_the_file_does(tmp_path: Path):
    original = _trained_looking_network(0)
    images = np.random.default_rng(0).integers(0, 256, (6, HEIGHT, WIDTH, 3), dtype=np.uint8)
    x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
    path = tmp_path / "layout.onnx"
    torch.onnx.export(original, x[:1], str(path), input_names=["image"], opset_version=17,
                      dynamic_axes={"image": {0: "batch"}}, dynamo=False)  # fmt: skip
    fresh = build(MODEL, HEIGHT)
    load_onnx_weights(fresh, path, file_sha256(path), images)
    with torch.no_grad():
        assert torch.allclose(fresh.eval()(x), original(x), atol=1e-4)
        # in training mode its batch norms see about the statistics they were given
        moved = (fresh.train()(x) - original(x))[:, 0].abs().mean()
    assert float(moved) < 0.05


def test_a_start_model_that_is_not_the_one_named_is_refused(tmp_path: Path):
    original = _trained_looking_network(1)
    path = tmp_path / "layout.onnx"
    torch.onnx.export(original, torch.zeros(1, 3, HEIGHT, WIDTH), str(path),
                      input_names=["image"], opset_version=17, dynamo=False)  # fmt: skip
    with pytest.raises(RuntimeError, match="is not the model this run starts from"):
        load_onnx_weights(
            build(MODEL, HEIGHT), path, "0" * 64, np.zeros((1, HEIGHT, WIDTH, 3), np.uint8)
        )
