"""Train the learned verifier from a config, export it to ONNX, check the export, write its card.

``python -m pipeline.training.train --config configs/verifier.json``

1. Builds (or reuses) the cached synthetic data (:mod:`pipeline.training.dataset`).
2. Trains with a fixed seed; a checkpoint is written every ``checkpoint_every``
   steps and at every epoch's end, and a stopped run resumes from it (the
   sampling order and the augmentation of step k depend only on the seed and k).
3. Picks the epoch with the best average precision on the held-out tours
   (synthetic, split by tour), chooses the operating threshold from their
   precision-recall curve, exports ONNX, compares onnxruntime's outputs with
   PyTorch's on the same batch, and writes ``models/verifier.onnx`` and its card
   ``models/verifier.json`` (input spec, data recipe, seed, metrics, sha256).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.files import file_sha256
from pipeline.training import dataset, metrics
from pipeline.training.config import load_config
from pipeline.training.model import (
    build,
    flops_per_sample,
    geometry_features,
    input_channels,
    parameter_count,
)

# Channel layout of the cached inputs (the config's channel order): which
# colour channels belong to pano a and pano b, for photometric jitter per camera.
COLOUR = {"floor": 3, "ceiling": 3, "door_floor": 3, "door_ceiling": 3}
# The input spec as the model card records it (door_resolution_m only for door_* channels).
CARD_INPUT_KEYS = (
    "name", "size", "resolution_m", "door_resolution_m", "channels", "mean", "std", "geometry"
)  # fmt: skip


def side_channels(channels: list[str]) -> dict[str, list[int]]:
    """Per side ("a", "b"), the first channel of each of its RGB views."""
    out: dict[str, list[int]] = {"a": [], "b": []}
    offset = 0
    for name in channels:
        plane, side = name.rsplit("_", 1)
        width = COLOUR.get(plane, 1)
        if width == 3:
            out[side].append(offset)
        offset += width
    return out


#: The per-sample rows of a cached tour, besides its inputs ``x`` (those it has).
CACHED_ROWS = ("y", "tolerance_share", "source", "kind", "wdo_type", "rotation_case", "geometry")


def load_split(files: list[Path]) -> dict[str, np.ndarray]:
    """Every cached sample of the given tours; the inputs go into one preallocated block."""
    files = [f for f in files if "x" in np.load(f).files]
    counts = [len(np.load(f)["y"]) for f in files]
    first = np.load(files[0])["x"]
    x = np.empty((sum(counts), *first.shape[1:]), np.uint8)
    parts: dict[str, list[np.ndarray]] = {}
    offset = 0
    for path, count in zip(files, counts, strict=True):
        with np.load(path) as data:
            x[offset : offset + count] = data["x"]
            for key in CACHED_ROWS:
                if key in data.files:
                    parts.setdefault(key, []).append(data[key])
            parts.setdefault("tour", []).append(np.full(count, int(data["seed"])))
        offset += count
    return {"x": x, **{k: np.concatenate(v) for k, v in parts.items()}}


def augment(
    x: torch.Tensor, sides: dict[str, list[int]], generator: torch.Generator
) -> torch.Tensor:
    """Random flips / quarter turns of the whole stack and photometric jitter per camera.

    Both panos' views are in pano a's frame, so one flip or turn applied to every
    channel is a mirrored or rotated scene with the same hypothesis, still right
    or still wrong. Exposure and white balance differ per camera, so pano a's and
    b's colour views are jittered independently (floor and ceiling of one pano alike).
    Multiplicative only: black (outside a BEV) stays black, as at inference.
    """
    n = x.shape[0]

    def some() -> torch.Tensor:
        return torch.nonzero(torch.rand(n, generator=generator) < 0.5).flatten()

    for flip in (lambda v: v.flip(3), lambda v: v.flip(2), lambda v: v.transpose(2, 3)):
        index = some()
        x[index] = flip(x[index])
    for starts in sides.values():
        gain = torch.empty(n, 1, 1, 1).uniform_(0.6, 1.4, generator=generator)
        tint = torch.empty(n, 3, 1, 1).uniform_(0.85, 1.15, generator=generator) * gain
        gamma = torch.empty(n, 1, 1, 1).uniform_(0.75, 1.35, generator=generator)
        for start in starts:
            view = x[:, start : start + 3]  # a view: changed in place
            view.clamp_(min=1e-4).log_().mul_(gamma).exp_().mul_(tint).clamp_(0.0, 1.0)
    return x


def to_unit(x_uint8: torch.Tensor) -> torch.Tensor:
    return x_uint8.float().div_(255.0)


def predict(
    net: torch.nn.Module,
    x: np.ndarray,
    spec: dict,
    geometry: np.ndarray | None = None,
    batch: int = 256,
) -> np.ndarray:
    """p(match) for cached uint8 inputs (and geometry rows), exactly as OnnxVerifier computes it."""
    net.eval()
    out = []
    with torch.no_grad():
        for start in range(0, len(x), batch):
            chunk = torch.from_numpy(x[start : start + batch]).float() / 255.0
            rows = None if geometry is None else torch.from_numpy(geometry[start : start + batch])
            logits = net((chunk - spec["mean"]) / spec["std"], rows)
            out.append(torch.softmax(logits, dim=1)[:, 1].numpy())
    return np.concatenate(out) if out else np.zeros(0)


def epoch_indices(
    y: np.ndarray,
    positive_fraction: float,
    seed: int,
    epoch: int,
    positive_weight: np.ndarray | None = None,
) -> np.ndarray:
    """One epoch's sample order: len(y) draws, ``positive_fraction`` of them positives.

    ``positive_weight`` (per sample) makes some positives likelier draws than others.
    """
    rng = np.random.default_rng([seed, 5, epoch])
    positives, negatives = np.flatnonzero(y), np.flatnonzero(~y)
    n_pos = int(round(positive_fraction * len(y)))
    p = None
    if positive_weight is not None:
        p = positive_weight[positives] / positive_weight[positives].sum()
    order = np.concatenate(
        [rng.choice(positives, n_pos, replace=True, p=p), rng.choice(negatives, len(y) - n_pos)]
    )
    return rng.permutation(order)


def train(config: dict, log=print) -> dict:
    tcfg, spec = config["train"], config["input"]
    seed = int(config["seed"])
    torch.set_num_threads(int(tcfg.get("threads", 2)))
    torch.manual_seed(seed)
    files = dataset.build_all(config, log)
    log(f"loading {len(files['train'])} training and {len(files['val'])} validation tours")
    train_data, val_data = load_split(files["train"]), load_split(files["val"])
    y_train = train_data["y"].astype(bool)
    log(
        f"train: {len(y_train)} samples, {int(y_train.sum())} positives; "
        f"val: {len(val_data['y'])} hypotheses, {int(val_data['y'].sum())} positives"
    )
    x_train = torch.from_numpy(train_data["x"])
    uses_geometry = geometry_features(spec) > 0
    geometry_train = torch.from_numpy(train_data["geometry"]) if uses_geometry else None
    geometry_val = val_data["geometry"] if uses_geometry else None
    # Cross-wall (rotation case 180) positives are rarer and harder: drawn more often.
    case_180_weight = float(tcfg.get("case_180_positive_weight", 1.0))
    positive_weight = np.where(train_data["rotation_case"] == 180, case_180_weight, 1.0)
    sides = side_channels(spec["channels"])

    net = build(config)
    optimiser = torch.optim.AdamW(
        net.parameters(), lr=float(tcfg["lr"]), weight_decay=float(tcfg["weight_decay"])
    )
    batch = int(tcfg["batch_size"])
    steps_per_epoch = len(y_train) // batch
    total_steps = steps_per_epoch * int(tcfg["epochs"])
    scheduler = torch.optim.lr_scheduler.OneCycleLR(
        optimiser, max_lr=float(tcfg["lr"]), total_steps=total_steps, pct_start=0.15
    )
    run_dir = Path(tcfg["checkpoint_dir"])
    run_dir.mkdir(parents=True, exist_ok=True)
    last, best = run_dir / "last.pt", run_dir / "best.pt"
    step, history, best_ap = 0, [], -1.0
    if last.is_file():
        state = torch.load(last, weights_only=False)
        net.load_state_dict(state["model"])
        optimiser.load_state_dict(state["optimiser"])
        scheduler.load_state_dict(state["scheduler"])
        step, history, best_ap = state["step"], state["history"], state["best_ap"]
        log(f"resumed from {last} at step {step}/{total_steps}")

    def checkpoint() -> None:
        state = {
            "model": net.state_dict(),
            "optimiser": optimiser.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "history": history,
            "best_ap": best_ap,
        }
        torch.save(state, last.with_suffix(".tmp"))
        os.replace(last.with_suffix(".tmp"), last)

    every = int(tcfg.get("checkpoint_every", 200))
    started = time.perf_counter()
    first_step = step
    while step < total_steps:
        epoch, within = divmod(step, steps_per_epoch)
        order = epoch_indices(
            y_train, float(tcfg["positive_fraction"]), seed, epoch, positive_weight
        )
        net.train()
        running = []
        for k in range(within, steps_per_epoch):
            index = torch.from_numpy(np.sort(order[k * batch : (k + 1) * batch]))
            generator = torch.Generator().manual_seed(seed * 1_000_003 + step)
            x = augment(to_unit(x_train[index]), sides, generator)
            x = (x - spec["mean"]) / spec["std"]
            target = torch.from_numpy(y_train[index.numpy()].astype(np.int64))
            rows = geometry_train[index] if geometry_train is not None else None
            loss = F.cross_entropy(net(x, rows), target)
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            scheduler.step()
            step += 1
            running.append(float(loss.detach()))
            if step % 50 == 0:
                rate = (step - first_step) / (time.perf_counter() - started)
                log(
                    f"step {step}/{total_steps} epoch {epoch} loss {np.mean(running[-50:]):.4f} "
                    f"lr {scheduler.get_last_lr()[0]:.5f} {rate * batch:.0f} samples/s, "
                    f"eta {(total_steps - step) / rate / 60:.1f} min"
                )
            # Not at an epoch's last step: that checkpoint follows its validation.
            if step % every == 0 and k < steps_per_epoch - 1:
                checkpoint()
        last_epoch = epoch == int(tcfg["epochs"]) - 1
        if (epoch + 1) % int(tcfg.get("validate_every", 1)) and not last_epoch:
            checkpoint()
            continue
        scores = predict(net, val_data["x"], spec, geometry_val)
        summary = metrics.summary(val_data["y"].astype(bool), scores)
        history.append(
            {"epoch": epoch, "step": step, "loss": float(np.mean(running)) if running else None,
             **summary}
        )  # fmt: skip
        log(f"epoch {epoch} val: {json.dumps(summary)}")
        if summary["average_precision"] > best_ap:
            best_ap = summary["average_precision"]
            torch.save(net.state_dict(), best)
        checkpoint()
    return {
        "net": net,
        "best": best,
        "history": history,
        "val": val_data,
        "train_counts": {"samples": len(y_train), "positives": int(y_train.sum())},
        "train_seconds": time.perf_counter() - started,
        "files": files,
    }


def input_names(spec: dict) -> list[str]:
    return [spec["name"]] + ([spec["geometry"]["name"]] if "geometry" in spec else [])


def export_onnx(net: torch.nn.Module, spec: dict, path: Path) -> None:
    net.eval()
    path.parent.mkdir(parents=True, exist_ok=True)
    dummy = [torch.zeros(1, input_channels(spec["channels"]), spec["size"], spec["size"])]
    if "geometry" in spec:
        dummy.append(torch.zeros(1, geometry_features(spec)))
    names = input_names(spec)
    torch.onnx.export(
        net,
        tuple(dummy),
        str(path),
        input_names=names,
        output_names=["logits"],
        dynamic_axes={**{name: {0: "n"} for name in names}, "logits": {0: "n"}},
        opset_version=17,
        dynamo=False,
    )


def equivalence_check(
    net: torch.nn.Module,
    path: Path,
    x_uint8: np.ndarray,
    spec: dict,
    geometry: np.ndarray | None = None,
) -> dict:
    """onnxruntime vs PyTorch on the same normalised batch; raises if they disagree."""
    import onnxruntime as ort

    x = (x_uint8.astype(np.float32) / 255.0 - spec["mean"]) / spec["std"]
    feeds = {spec["name"]: x}
    if geometry is not None:
        feeds[spec["geometry"]["name"]] = geometry.astype(np.float32)
    net.eval()
    with torch.no_grad():
        rows = None if geometry is None else torch.from_numpy(feeds[spec["geometry"]["name"]])
        expected = net(torch.from_numpy(x), rows).numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    actual = session.run(None, feeds)[0]
    p_expected = torch.softmax(torch.from_numpy(expected), 1)[:, 1].numpy()
    p_actual = torch.softmax(torch.from_numpy(actual), 1)[:, 1].numpy()
    result = {
        "samples": int(len(x)),
        "max_abs_logit_diff": float(np.max(np.abs(expected - actual))),
        "max_abs_probability_diff": float(np.max(np.abs(p_expected - p_actual))),
    }
    if result["max_abs_logit_diff"] > 1e-3 or result["max_abs_probability_diff"] > 1e-4:
        raise RuntimeError(f"ONNX export disagrees with PyTorch: {result}")
    return result


def finish(
    config: dict,
    result: dict,
    model_path: Path,
    log=print,
    config_path: Path = Path("configs/verifier.json"),
) -> dict:
    spec, tcfg = config["input"], config["train"]
    net = build(config)
    net.load_state_dict(torch.load(result["best"], weights_only=True))
    net.eval()
    val = result["val"]
    y_val = val["y"].astype(bool)
    geometry_val = val.get("geometry") if "geometry" in spec else None
    scores = predict(net, val["x"], spec, geometry_val)
    threshold, rule = metrics.choose_threshold(y_val, scores, float(tcfg["target_precision"]))
    val_metrics = metrics.at_threshold(y_val, scores, threshold)
    val_metrics["average_precision"] = metrics.average_precision(y_val, scores)
    by_source = {
        name: metrics.at_threshold(y_val[val["source"] == k], scores[val["source"] == k], threshold)
        for k, name in enumerate(dataset.SOURCES)
    }
    by_type = {
        f"{t}/{case}": metrics.at_threshold(y_val[m], scores[m], threshold)
        for t in ("door", "window", "opening")
        for case in (0, 180)
        if (m := (val["wdo_type"] == t) & (val["rotation_case"] == case)).any()
    }
    plot = Path(tcfg.get("pr_curve", "docs/verifier_pr_curve.png"))
    metrics.plot_pr_curve(y_val, scores, threshold, plot, val["source"], dataset.SOURCES)
    log(f"threshold {threshold:.3f} ({rule}); val {json.dumps(val_metrics)}")

    export_onnx(net, spec, model_path)
    rng = np.random.default_rng(int(config["seed"]))
    sample = np.sort(rng.choice(len(y_val), min(256, len(y_val)), replace=False))
    equivalence = equivalence_check(
        net,
        model_path,
        val["x"][sample],
        spec,
        None if geometry_val is None else geometry_val[sample],
    )
    log(f"equivalence: {json.dumps(equivalence)}")
    seeds = dataset.tour_seeds(config["data"])
    card = {
        "sha256": file_sha256(model_path),
        "input": {k: spec[k] for k in CARD_INPUT_KEYS if k in spec},
        "output": "logits (n, 2); softmax, class 1 = the alignment is right",
        "inputs": input_names(spec),
        "threshold": round(float(threshold), 4),
        "threshold_rule": rule,
        "seed": int(config["seed"]),
        "model": {
            "architecture": "ResNet-style (BasicBlocks), global average pool, linear"
            + (
                " over pooled features and an MLP embedding of the geometry input"
                if "geometry" in spec
                else ""
            ),  # fmt: skip
            **config["model"],
            "parameters": parameter_count(net),
            "flops_per_sample": flops_per_sample(
                net, input_channels(spec["channels"]), spec["size"], geometry_features(spec)
            ),
            "onnx_bytes": model_path.stat().st_size,
        },
        "recipe": {
            "config": str(config_path),
            "command": f"python -m pipeline.training.train --config {config_path}",
            "data": config["data"],
            "train_tour_seeds": [seeds["train"][0], seeds["train"][-1]],
            "val_tour_seeds": [seeds["val"][0], seeds["val"][-1]],
            "train_tours_used": len(result["files"]["train"]),
            "val_tours_used": len(result["files"]["val"]),
            "train_samples": result["train_counts"],
            "training": tcfg,
            "train_minutes": round(result["train_seconds"] / 60.0, 1),
            "torch": torch.__version__,
            "trained_on": "synthetic tours only (pipeline.synth); no ZInD data",
        },
        "metrics": {
            "validation": val_metrics,
            "validation_by_layouts": by_source,
            "validation_by_type": by_type,
            "history": result["history"],
        },
        "equivalence": equivalence,
    }
    model_path.with_suffix(".json").write_text(json.dumps(card, indent=2) + "\n")
    log(f"wrote {model_path} ({model_path.stat().st_size} bytes) and its card")
    return card


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", type=Path, default=Path("configs/verifier.json"))
    parser.add_argument("--model", type=Path, default=Path("models/verifier.onnx"))
    args = parser.parse_args(argv)
    os.environ.setdefault("OMP_NUM_THREADS", "2")
    config = load_config(args.config)

    def log(message: str) -> None:
        print(time.strftime("%H:%M:%S"), message, flush=True)

    result = train(config, log)
    finish(config, result, args.model, log, config_path=args.config)


if __name__ == "__main__":
    main()
