"""Train the layout model from a config, export it to ONNX, check the export, write its card.

``python -m pipeline.training.layout_train --config configs/layout.json``

1. Builds (or reuses) the cached synthetic data (:mod:`pipeline.training.layout_data`).
2. Trains with a fixed seed: the sample order and the augmentation of step k depend only
   on the seed and k, a checkpoint is written every ``checkpoint_every`` steps and at
   every epoch's end, and a stopped run resumes from the last one.
3. Scores every epoch on the held-out synthetic homes (2D IoU of the floor polygon, the
   metric the benchmarks report) and keeps the best epoch's weights.
4. Exports that epoch to ONNX, compares onnxruntime's outputs with PyTorch's on held-out
   images, and writes ``models/layout.onnx`` and its card ``models/layout.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.files import atomic_write_json, file_sha256
from pipeline.training import clutter, layout_data
from pipeline.training.config import load_config
from pipeline.training.layout_model import OUTPUTS, LayoutNet, build

WDO_CLASS_WEIGHTS = (1.0, 2.0, 2.0, 2.0)  # none, door, window, opening


def _smooth_field(
    shape: tuple[int, int], cells: tuple[int, int], generator: torch.Generator
) -> torch.Tensor:
    """A low-frequency random field (mean 0, unit-ish scale) of ``shape``."""
    coarse = torch.randn(1, 1, *cells, generator=generator)
    return F.interpolate(coarse, size=shape, mode="bicubic", align_corners=False)[0, 0]


def randomise_surfaces(
    image: torch.Tensor, labels: torch.Tensor, generator: torch.Generator, detail: bool = False
) -> torch.Tensor:
    """Recolour and retexture each kind of surface of one render on its own.

    The renderer's floors, walls, doors and furniture come from a few palettes and
    textures; real homes have many more. Per surface kind (``render.LABEL_CODES``): a
    random brightness and tint, a low-frequency texture (carpet, wood, stains, uneven
    light), windows blown out toward white, and sunlit patches on the floor. The room's
    geometry, and so every target, is unchanged. With ``detail``, each surface also gets a
    fine texture (one to four pixels: carpet pile, wood grain, tile speckle), which the
    renderer's smooth materials lack and real photographs are full of.
    """
    _, h, w = image.shape
    out = image.clone()
    same_floor = bool(torch.rand(1, generator=generator) < 0.6)
    floor_gain = None
    for code in range(1, 8):
        mask = labels == code
        if not mask.any():
            continue
        if code == 2 and same_floor and floor_gain is not None:
            gain = floor_gain
        else:
            brightness = torch.exp(0.3 * torch.randn(1, generator=generator))
            tint = torch.exp(0.06 * torch.randn(3, generator=generator))
            gain = (brightness * tint).view(3, 1, 1)
            if code == 1:
                floor_gain = gain
        cells = (int(torch.randint(2, 9, (1,), generator=generator)),) * 2
        amplitude = 0.3 * float(torch.rand(1, generator=generator))
        texture = torch.exp(amplitude * _smooth_field((h, w), (cells[0], 2 * cells[1]), generator))
        if detail:
            grain = 2 ** int(torch.randint(0, 3, (1,), generator=generator))
            fine = 0.1 * float(torch.rand(1, generator=generator))
            texture = texture * torch.exp(
                fine * _smooth_field((h, w), (h // grain, w // grain), generator)
            )
        out = torch.where(mask, out * gain * texture, out)
    windows = labels == 5
    if windows.any() and torch.rand(1, generator=generator) < 0.5:
        blow = 0.3 + 0.7 * float(torch.rand(1, generator=generator))
        out = torch.where(windows, out * (1 - blow) + blow, out)
    floor = (labels == 1) | (labels == 2)
    if floor.any() and torch.rand(1, generator=generator) < 0.5:
        rows = torch.arange(h).view(h, 1).float()
        cols = torch.arange(w).view(1, w).float()
        centre_row = h * (0.62 + 0.3 * float(torch.rand(1, generator=generator)))
        centre_col = w * float(torch.rand(1, generator=generator))
        half_h = h * (0.03 + 0.12 * float(torch.rand(1, generator=generator)))
        half_w = w * (0.03 + 0.15 * float(torch.rand(1, generator=generator)))
        dc = torch.remainder(cols - centre_col + w / 2, w) - w / 2
        patch = (((rows - centre_row) / half_h) ** 2 + (dc / half_w) ** 2) < 1.0
        sun = 1.5 + 1.5 * float(torch.rand(1, generator=generator))
        out = torch.where(floor & patch, out * sun, out)
    light = torch.exp(0.2 * _smooth_field((h, w), (3, 6), generator))
    return (out * light).clamp(0, 1)


def augment(
    images: torch.Tensor,
    targets: dict[str, torch.Tensor],
    generator: torch.Generator,
    labels: torch.Tensor | None = None,
    detail: bool = False,
    with_clutter: bool = False,
    ceiling_paste: float = 0.0,
) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """Random yaw (a roll of columns), mirror, surface randomisation (where ``labels`` are
    given, see :func:`randomise_surfaces`), with ``with_clutter`` the photographs' clutter
    (:func:`pipeline.training.clutter.add_clutter`, also needs ``labels``), with probability
    ``ceiling_paste`` another image's ceiling pixels over an image's (a ceiling line that
    belies the floor, so the floor boundary is read from the floor; that image's ceiling
    target then weighs nothing, ``targets["ceiling_weight"]``) and camera-like photometric
    changes.

    Rolling and mirroring move every per-column target with its column; a mirror keeps
    rows. Photometric changes stand in for real cameras' exposure, white balance,
    contrast, saturation, noise and blur, which the renderer covers only in part.
    """
    b, _, _, w = images.shape
    shifts = torch.randint(0, w, (b,), generator=generator)
    flips = torch.rand(b, generator=generator) < 0.5
    out_images = torch.empty_like(images)
    out_targets = {key: torch.empty_like(value) for key, value in targets.items()}
    moved_labels = []
    for k in range(b):
        shift = int(shifts[k])
        image = torch.roll(images[k], shift, dims=-1)
        moved = {key: torch.roll(value[k], shift, dims=-1) for key, value in targets.items()}
        if flips[k]:
            image = torch.flip(image, dims=[-1])
            moved = {key: torch.flip(value, dims=[-1]) for key, value in moved.items()}
        if labels is not None:
            label = torch.roll(labels[k], shift, dims=-1)
            if flips[k]:
                label = torch.flip(label, dims=[-1])
            moved_labels.append(label)
            image = randomise_surfaces(image, label, generator, detail)
            if with_clutter:
                rng = np.random.default_rng(int(torch.randint(0, 2**31, (1,), generator=generator)))
                cluttered = clutter.add_clutter(
                    image.permute(1, 2, 0).numpy(),
                    label.numpy(),
                    moved["floor_v"].numpy(),
                    moved["corner"].numpy(),
                    rng,
                )
                image = torch.from_numpy(cluttered).permute(2, 0, 1)
        out_images[k] = image
        for key, value in moved.items():
            out_targets[key][k] = value
    if ceiling_paste > 0 and moved_labels and b > 1:
        pasted = torch.rand(b, generator=generator) < ceiling_paste
        others = (torch.arange(b) + 1 + torch.randint(0, b - 1, (b,), generator=generator)) % b
        sources = out_images.clone()
        weight = torch.ones(b)
        for k in torch.nonzero(pasted).flatten().tolist():
            source = int(others[k])
            ceiling = moved_labels[source] == clutter.CEILING_CODE
            out_images[k] = torch.where(ceiling, sources[source], out_images[k])
            weight[k] = 0.0
        out_targets["ceiling_weight"] = weight

    def draw(*shape: int) -> torch.Tensor:
        return torch.rand(*shape, generator=generator)

    x = out_images
    gain = torch.exp(0.35 * torch.randn(b, 1, 1, 1, generator=generator))
    balance = torch.exp(0.07 * torch.randn(b, 3, 1, 1, generator=generator))
    x = (x * gain * balance).clamp(0, 1)
    gamma = torch.exp(0.25 * torch.randn(b, 1, 1, 1, generator=generator))
    x = x.clamp_min(1e-4) ** gamma
    grey = x.mean(dim=1, keepdim=True)
    saturation = 0.5 + 0.8 * draw(b, 1, 1, 1)
    x = grey + (x - grey) * saturation
    mean = x.mean(dim=(1, 2, 3), keepdim=True)
    contrast = 0.7 + 0.8 * draw(b, 1, 1, 1)
    x = mean + (x - mean) * contrast
    blur = draw(b) < 0.3
    if blur.any():
        x[blur] = F.avg_pool2d(F.pad(x[blur], (1, 1, 1, 1), mode="replicate"), 3, stride=1)
    x = x + 0.03 * draw(b, 1, 1, 1) * torch.randn(x.shape, generator=generator)
    return x.clamp(0, 1), out_targets


def losses(out: torch.Tensor, targets: dict[str, torch.Tensor], height: int) -> dict:
    floor, log_scale, ceiling = out[:, 0], out[:, 1], out[:, 2]
    # Laplace negative log-likelihood in pixels: the scale is the model's own uncertainty
    scale_px = torch.exp(log_scale) * height
    floor_error = (floor - targets["floor_v"]).abs() * height
    floor_nll = (floor_error / scale_px + torch.log(scale_px)).mean()
    ceiling_error = (ceiling - targets["ceiling_v"]).abs() * height
    weight = targets.get("ceiling_weight")
    if weight is None:
        ceiling_l1 = ceiling_error.mean()
    else:
        ceiling_l1 = (ceiling_error * weight[:, None]).sum() / (
            weight.sum() * ceiling_error.shape[1]
        ).clamp_min(1.0)
    corner = F.binary_cross_entropy_with_logits(
        out[:, 3], targets["corner"], pos_weight=torch.tensor(4.0)
    )
    wdo = F.cross_entropy(
        out[:, 4:8], targets["wdo"].long(), weight=torch.tensor(WDO_CLASS_WEIGHTS)
    )
    total = floor_nll + 0.5 * ceiling_l1 + corner + wdo
    return {
        "total": total,
        "floor_nll": floor_nll,
        "floor_px": floor_error.mean(),
        "ceiling_px": ceiling_l1,
        "corner": corner,
        "wdo": wdo,
    }


def to_tensors(split: dict[str, np.ndarray], index: np.ndarray) -> tuple[torch.Tensor, dict]:
    images = torch.from_numpy(split["images"][index]).permute(0, 3, 1, 2).float() / 255.0
    targets = {
        key: torch.from_numpy(split[key][index].astype(np.float32))
        for key in ("floor_v", "ceiling_v", "corner", "wdo")
    }
    return images, targets


def predict(model: torch.nn.Module, images: np.ndarray, batch: int = 64) -> np.ndarray:
    model.eval()
    outs = []
    with torch.no_grad():
        for k in range(0, len(images), batch):
            x = torch.from_numpy(images[k : k + batch]).permute(0, 3, 1, 2).float() / 255.0
            outs.append(model(x).numpy())
    return np.concatenate(outs)


def evaluate(outputs: np.ndarray, split: dict[str, np.ndarray]) -> dict[str, float]:
    """Held-out figures from network outputs: 2D IoU of the post-processed floor polygon
    against the room polygon, floor boundary error, W/D/O column accuracy."""
    from pipeline.layout_model import decode_columns
    from pipeline.synth.metrics import polygon_iou

    ious = []
    offsets = np.concatenate([[0], np.cumsum(split["polygon_sizes"])])
    for k in range(len(outputs)):
        truth = split["polygon_points"][offsets[k] : offsets[k + 1]].astype(np.float64)
        decoded = decode_columns(outputs[k], float(split["camera_height_m"][k]))
        ious.append(polygon_iou(decoded.polygon, truth))
    height_px = split["images"].shape[1]
    floor_px = np.abs(outputs[:, 0] - split["floor_v"]).mean() * height_px
    wdo_acc = (outputs[:, 4:8].argmax(axis=1) == split["wdo"]).mean()
    return {
        "iou_mean": float(np.mean(ious)),
        "iou_median": float(np.median(ious)),
        "floor_px": float(floor_px),
        "wdo_column_accuracy": float(wdo_acc),
    }


def _torch_convolutions(model: LayoutNet) -> list[tuple[nn.Module, nn.Module | None]]:
    """The network's convolutions in the order they run, each with the batch norm after it."""
    pairs: list[tuple[nn.Module, nn.Module | None]] = []
    for stage in model.stages:
        pairs += [(stage.down.conv, stage.down.bn), (stage.conv, stage.bn)]
    pairs.append((model.squeeze[0], model.squeeze[1]))
    pairs += [(block.conv, block.bn) for block in model.columns]
    pairs += [(model.head[0], None), (model.head[2], None)]
    return pairs


def load_onnx_weights(model: LayoutNet, path: Path, sha256: str, images: np.ndarray) -> None:
    """Start ``model`` from an exported ONNX file of the same network.

    The export folds each batch norm into the convolution before it. Each fold is undone
    so that the network computes exactly what the file does, in evaluation and (near
    enough) in training: the batch norm takes the statistics of its input over ``images``
    (uint8 RGB, a held-out sample), scale sqrt(var + eps) and shift mean + the folded bias.
    Checked against onnxruntime on those images.
    """
    import onnx
    import onnxruntime as ort

    actual = file_sha256(path)
    if actual != sha256:
        raise RuntimeError(
            f"{path}: sha256 {actual[:12]}… is not the model this run starts from "
            f"({sha256[:12]}…); restore that file (git log -- {path}) to rerun it"
        )
    graph = onnx.load(str(path)).graph
    weights = {t.name: onnx.numpy_helper.to_array(t) for t in graph.initializer}
    folded = [
        (weights[node.input[1]], weights[node.input[2]])
        for node in graph.node
        if node.op_type == "Conv"
    ]
    pairs = _torch_convolutions(model)
    if len(folded) != len(pairs):
        raise RuntimeError(f"{path}: {len(folded)} convolutions, the network has {len(pairs)}")
    statistics: dict[nn.Module, torch.Tensor] = {}
    with torch.no_grad():
        for (conv, bn), (weight, bias) in zip(pairs, folded, strict=True):
            if tuple(conv.weight.shape) != weight.shape:
                raise RuntimeError(
                    f"{path}: a convolution of shape {weight.shape}, not {tuple(conv.weight.shape)}"
                )
            conv.weight.copy_(torch.tensor(weight))
            if bn is None:
                conv.bias.copy_(torch.tensor(bias))
                continue
            bn.weight.fill_(1.0)
            bn.bias.copy_(torch.tensor(bias))
            bn.running_mean.zero_()
            bn.running_var.fill_(1.0 - bn.eps)
        hooks = [
            bn.register_forward_pre_hook(
                lambda module, inputs: statistics.__setitem__(module, inputs[0])
            )
            for _, bn in pairs
            if bn is not None
        ]
        x = torch.from_numpy(images).permute(0, 3, 1, 2).float() / 255.0
        model.eval()
        model(x)
        for hook in hooks:
            hook.remove()
        for bn, value in statistics.items():
            axes = [0] + list(range(2, value.dim()))
            mean, var = value.mean(dim=axes), value.var(dim=axes, unbiased=False)
            bn.bias.add_(mean)
            bn.weight.copy_(torch.sqrt(var + bn.eps))
            bn.running_mean.copy_(mean)
            bn.running_var.copy_(var)
        expected = model(x).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(None, {session.get_inputs()[0].name: x.numpy()})[0]
    difference = float(np.abs(expected - got).max())
    if difference > 1e-3:
        raise RuntimeError(f"{path}: the unfolded network differs from the file by {difference}")
    print(f"[layout train] started from {path} (max difference {difference:.1e})", flush=True)


def selection_iou(figures: dict) -> float:
    """What chooses the best epoch: held-out 2D IoU, averaged with the same homes'
    cluttered IoU where the run measures it."""
    if "cluttered_iou_mean" in figures:
        return 0.5 * (figures["iou_mean"] + figures["cluttered_iou_mean"])
    return figures["iou_mean"]


def _save_checkpoint(path: Path, state: dict) -> None:
    tmp = path.with_suffix(".tmp")
    torch.save(state, tmp)
    os.replace(tmp, path)


def train(config: dict) -> tuple[torch.nn.Module, dict]:
    data, settings = config["data"], config["train"]
    torch.set_num_threads(int(settings.get("threads", 2)))
    seed = int(config["seed"])
    torch.manual_seed(seed)
    layout_data.build(data)
    train_split = layout_data.load(data, "train")
    val_split = layout_data.load(data, "val")
    # with clutter in training, epochs are chosen on clean and cluttered held-out homes alike
    cluttered_val = (
        clutter.cluttered_split(val_split, clutter.HELDOUT_SEED)
        if settings.get("clutter")
        else None
    )
    n = len(train_split["images"])
    height = int(data["input_size"][1])
    print(f"[layout train] {n} training panos, {len(val_split['images'])} held-out", flush=True)

    model = build(config["model"], height)
    run_dir = Path(settings["checkpoint_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    last = run_dir / "last.pt"
    parent = settings.get("init_from_config")
    if last.is_file():
        pass  # a resumed run takes its weights from its own checkpoint below
    elif settings.get("init_from_onnx"):  # fine-tuning a shipped model
        start_model = settings["init_from_onnx"]
        load_onnx_weights(
            model, Path(start_model["path"]), start_model["sha256"], val_split["images"][:64]
        )
    elif parent:  # fine-tuning: start from another run's best epoch (trained first if need be)
        parent_config = load_config(parent)
        if not (Path(parent_config["train"]["checkpoint_dir"]) / "best.pt").is_file():
            train(parent_config)
        model.load_state_dict(best_checkpoint(parent_config)[0].state_dict())
    epochs, batch = int(settings["epochs"]), int(settings["batch_size"])
    steps_per_epoch = n // batch
    total_steps = epochs * steps_per_epoch
    optimizer = torch.optim.AdamW(
        model.parameters(), lr=float(settings["lr"]), weight_decay=float(settings["weight_decay"])
    )
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimizer, max_lr=float(settings["lr"]), total_steps=total_steps, pct_start=0.1
    )
    step, history, best = 0, [], {"epoch": -1, "iou_mean": -1.0}
    if last.is_file():
        state = torch.load(last, weights_only=False)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        step, history, best = state["step"], state["history"], state["best"]
        print(f"[layout train] resumed at step {step}/{total_steps}", flush=True)

    def checkpoint() -> None:
        _save_checkpoint(
            last,
            {
                "model": model.state_dict(),
                "optimizer": optimizer.state_dict(),
                "scheduler": scheduler.state_dict(),
                "step": step,
                "history": history,
                "best": best,
            },
        )

    def batch_of(step: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Step ``step``'s augmented batch: it depends on the seed and the step alone."""
        epoch, within = divmod(step, steps_per_epoch)
        order = np.random.default_rng([seed, epoch]).permutation(n)
        index = np.sort(order[within * batch : (within + 1) * batch])
        generator = torch.Generator().manual_seed(seed * 1000003 + step)
        labels = (
            torch.from_numpy(train_split["labels"][index])
            if settings.get("surface_randomisation") and "labels" in train_split
            else None
        )
        return augment(
            *to_tensors(train_split, index),
            generator,
            labels,
            bool(settings.get("detail_texture")),
            bool(settings.get("clutter")),
            float(settings.get("ceiling_paste", 0.0)),
        )

    start, first_step = time.perf_counter(), step
    running: dict[str, float] = {}
    # the next batch is augmented in a thread while the network trains on this one
    prefetch = ThreadPoolExecutor(1)
    upcoming = prefetch.submit(batch_of, step)
    while step < total_steps:
        epoch = step // steps_per_epoch
        images, targets = upcoming.result()
        if step + 1 < total_steps:
            upcoming = prefetch.submit(batch_of, step + 1)
        model.train()
        parts = losses(model(images), targets, height)
        optimizer.zero_grad()
        parts["total"].backward()
        optimizer.step()
        scheduler.step()
        step += 1
        for key, value in parts.items():
            running[key] = running.get(key, 0.0) + float(value.detach())
        if step % 20 == 0:
            mean = {key: value / 20 for key, value in running.items()}
            running = {}
            rate = (step - first_step) / max(time.perf_counter() - start, 1e-9)
            print(
                f"[layout train] step {step}/{total_steps} epoch {epoch + 1} "
                + " ".join(f"{key} {value:.3f}" for key, value in mean.items())
                + f" ({rate:.2f} steps/s in this run)",
                flush=True,
            )
        if step % steps_per_epoch == 0:
            figures = evaluate(predict(model, val_split["images"]), val_split)
            if cluttered_val is not None:
                cluttered = evaluate(predict(model, cluttered_val), val_split)
                figures["cluttered_iou_mean"] = cluttered["iou_mean"]
            figures["epoch"] = epoch + 1
            history.append(figures)
            print(f"[layout train] epoch {epoch + 1} held-out {figures}", flush=True)
            if selection_iou(figures) > selection_iou(best):
                best = figures
                _save_checkpoint(run_dir / "best.pt", {"model": model.state_dict(), **figures})
            checkpoint()
        elif step % int(settings["checkpoint_every"]) == 0:
            checkpoint()
    prefetch.shutdown()
    return best_checkpoint(config)


def best_checkpoint(config: dict) -> tuple[torch.nn.Module, dict]:
    """The run's best epoch (by held-out 2D IoU) and its history."""
    run_dir = Path(config["train"]["checkpoint_dir"])
    model = build(config["model"], int(config["data"]["input_size"][1]))
    model.load_state_dict(torch.load(run_dir / "best.pt", weights_only=False)["model"])
    model.eval()
    last = torch.load(run_dir / "last.pt", weights_only=False)
    return model, {"history": last["history"], "best": last["best"]}


def export(model: torch.nn.Module, config: dict, summary: dict, out: Path) -> dict:
    """ONNX export, checked against PyTorch on held-out images, and the model card."""
    import onnxruntime as ort

    data = config["data"]
    width, height = data["input_size"]
    val_split = layout_data.load(data, "val")
    sample = torch.from_numpy(val_split["images"][:8]).permute(0, 3, 1, 2).float() / 255.0
    tmp = out.with_suffix(".tmp.onnx")
    torch.onnx.export(
        model,
        sample[:1],
        str(tmp),
        input_names=["image"],
        output_names=["columns"],
        dynamic_axes={"image": {0: "batch"}, "columns": {0: "batch"}},
        opset_version=17,
        dynamo=False,
    )
    session = ort.InferenceSession(str(tmp), providers=["CPUExecutionProvider"])
    with torch.no_grad():
        expected = model(sample).numpy()
    got = session.run(None, {"image": sample.numpy()})[0]
    max_diff = float(np.abs(expected - got).max())
    if max_diff > 1e-3:
        raise RuntimeError(f"ONNX export differs from PyTorch by {max_diff}")
    os.replace(tmp, out)
    card = {
        "name": "panoplan layout model",
        "file": out.name,
        "sha256": file_sha256(out),
        "size_bytes": out.stat().st_size,
        "input": {
            "name": "image",
            "layout": "NCHW",
            "width": int(width),
            "height": int(height),
            "channels": "RGB",
            "range": [0.0, 1.0],
            "resize": "cv2.INTER_AREA from the equirectangular panorama",
        },
        "output": {"name": "columns", "channels": list(OUTPUTS)},
        "training": {
            "data": "panoplan synth homes only (no ZInD or other dataset); recipe below",
            "data_recipe": data,
            "model": config["model"],
            "train": config["train"],
            "seed": config["seed"],
        },
        "onnx_max_abs_diff_vs_pytorch": max_diff,
        "heldout_synthetic": summary["best"],
        "history": summary["history"],
    }
    return card


def main() -> int:
    parser = argparse.ArgumentParser(description="Train and export the layout model.")
    parser.add_argument("--config", type=Path, default=Path("configs/layout.json"))
    parser.add_argument("--model", type=Path, default=Path("models/layout.onnx"))
    parser.add_argument(
        "--export-only", action="store_true", help="export the run's best checkpoint as it is"
    )
    args = parser.parse_args()
    config = load_config(args.config)
    if args.export_only:
        model, summary = best_checkpoint(config)
    else:
        model, summary = train(config)
    args.model.parent.mkdir(parents=True, exist_ok=True)
    card = export(model, config, summary, args.model)
    card_path = args.model.with_suffix(".json")
    if card_path.is_file():  # keep figures other tools added (benchmark results)
        previous = json.loads(card_path.read_text())
        card = {**{k: v for k, v in previous.items() if k.startswith("benchmark")}, **card}
    atomic_write_json(card_path, card)
    print(f"[layout train] wrote {args.model} and {card_path}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
