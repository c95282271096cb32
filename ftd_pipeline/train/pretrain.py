"""`ftd pretrain-selector`: the selector and encoder learn offline from eta2*L_reward + eta3*L_dynamic.

Checkpoints carry their full configuration and the fingerprint of the segment cache they
trained on; `--resume` continues the step count. Validation episodes are held out by
episode; at the end the selector's focus metrics are measured on them against ground truth.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ftd_pipeline.errors import FtdError
from ftd_pipeline.models.ftd import FTDModel, ModelConfig
from ftd_pipeline.models.selector import TOKEN_ENCODERS

# Presets fill in what the user did not set. "cpu" makes offline training practical on a
# few CPU cores: a smaller batch and the pooled token encoder (one CNN pass per frame).
PRESETS = {"paper": {"batch_size": 128, "token_encoder": "faithful"},
           "cpu": {"batch_size": 32, "token_encoder": "pooled"}}
CHECKPOINT_KIND = "ftd-selector"


@dataclass
class PretrainConfig:
    root: str
    out: str = "data/selector.pt"
    steps: int = 1000
    backend: str = "felzenszwalb"
    checkpoint: str | None = None  # MobileSAM weights, when backend is mobilesam
    preset: str = "paper"
    batch_size: int | None = None
    token_encoder: str | None = None
    device: str = "cpu"
    lr: float = 3e-4
    eta2: float = 1.0  # weight of L_reward
    eta3: float = 1.0  # weight of L_dynamic
    val_fraction: float = 0.2
    eval_every: int = 250
    save_every: int = 250
    seed: int = 0
    resume: bool = False
    quiet: bool = False
    model: dict = field(default_factory=dict)  # ModelConfig overrides (sizes)

    def __post_init__(self):
        if self.preset not in PRESETS:
            raise FtdError(f"unknown preset {self.preset!r}; choose one of: {', '.join(PRESETS)}")
        for key, value in PRESETS[self.preset].items():
            if getattr(self, key) is None:
                setattr(self, key, value)
        if self.token_encoder not in TOKEN_ENCODERS:
            raise FtdError(f"unknown token encoder {self.token_encoder!r}; choose one of: {', '.join(TOKEN_ENCODERS)}")
        if self.steps < 1 or self.batch_size < 1:
            raise FtdError("--steps and --batch-size must be at least 1")


def run_folder(checkpoint: Path) -> Path:
    """data/selector.pt -> data/selector/: the run's metrics.json and pictures."""
    return Path(checkpoint).with_suffix("")


def save_checkpoint(path: Path, payload: dict) -> None:
    """Atomic: a checkpoint being written never replaces the last good one half-way."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save(payload, tmp)
    os.replace(tmp, path)


def load_checkpoint(path: Path) -> dict:
    try:
        payload = torch.load(path, map_location="cpu", weights_only=False)
    except FileNotFoundError:
        raise FtdError(f"checkpoint {path} does not exist") from None
    except Exception as exc:
        raise FtdError(f"cannot read checkpoint {path}: {exc.__class__.__name__}") from None
    if not isinstance(payload, dict) or payload.get("kind") != CHECKPOINT_KIND:
        raise FtdError(f"{path} is not a selector checkpoint written by `ftd pretrain-selector`")
    return payload


def check_compatible(payload: dict, task: str, image_size: tuple[int, int], path) -> None:
    if payload["task"] != task:
        raise FtdError(f"checkpoint {path} was trained on task {payload['task']!r}, not {task!r}")
    if tuple(payload["image_size"]) != tuple(image_size):
        raise FtdError(f"checkpoint {path} was trained on {payload['image_size']} frames, not {list(image_size)}")


def model_from_checkpoint(payload: dict) -> FTDModel:
    model = FTDModel(ModelConfig(**payload["model_config"]))
    model.load_state_dict(payload["state_dict"])
    return model


def evaluate_losses(model, store, transitions: np.ndarray, batch_size: int, device) -> dict:
    model.eval()
    totals = {"reward": 0.0, "dynamic": 0.0}
    with torch.no_grad():
        for start in range(0, len(transitions), batch_size):
            t = transitions[start : start + batch_size]
            losses = model.losses(store.batch(t, device))
            for key in totals:
                totals[key] += float(losses[key]) * len(t)
    model.train()
    return {key: value / max(len(transitions), 1) for key, value in totals.items()}


def selector_focus_metrics(model, store, transitions: np.ndarray, batch_size: int, device) -> dict:
    """The design's selector metrics on the current frame of each held-out transition."""
    from ftd_pipeline.train import focus

    model.eval()
    attention, purities, valid, success = [], [], [], []
    with torch.no_grad():
        for start in range(0, len(transitions), batch_size):
            t = transitions[start : start + batch_size]
            obs = store.observation(t, device)
            _, att = model.selector(obs["frames"], obs["masks"], obs["valid"])
            masks, ok = store.unpack_masks(t), store.valid[t]
            agent = store.agent_masks(t)
            seg = focus.segmenter_focus(masks, ok, agent)
            attention.append(att[:, -1].cpu().numpy())
            purities.append(seg["purity"])
            valid.append(ok)
            success.append(seg["success"] & agent.any(axis=(1, 2)))
    model.train()
    result = focus.selector_focus(np.concatenate(attention), np.concatenate(purities), np.concatenate(valid),
                                  np.concatenate(success))
    result["segmenter_success"] = float(np.concatenate(success).mean())
    return result


def loss_curve_png(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    for key, style in (("train_reward", "C0-"), ("train_dynamic", "C1-"), ("val_reward", "C0o--"), ("val_dynamic", "C1o--")):
        points = [(h["step"], h[key]) for h in history if key in h]
        if points:
            ax.plot(*zip(*points), style, label=key.replace("_", " "), markersize=3)
    ax.set_xlabel("step")
    ax.set_ylabel("MSE")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title("pretrain-selector losses")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def pretrain(config: PretrainConfig) -> dict:
    from ftd_pipeline.data import dataset as ds
    from ftd_pipeline.data.offline import build_store, split_episodes
    from ftd_pipeline.devices import check_device

    root, out = Path(config.root), Path(config.out)
    check_device(config.device)
    device = torch.device(config.device)
    if not ds.is_dataset(root):
        raise FtdError(f"{root} is not an ftd dataset (make one with `ftd collect --out {root}`)")
    task = ds.read_collect_config(root)["task"]
    resumed = load_checkpoint(out) if config.resume and out.exists() else None
    if config.resume and resumed is None:
        raise FtdError(f"--resume: there is no checkpoint at {out} to continue")
    if out.exists() and not config.resume:
        raise FtdError(f"{out} already exists; pass --resume to continue it, or choose another --out")

    store = build_store(root, config.backend, config.checkpoint, quiet=config.quiet)
    if resumed is not None:
        check_compatible(resumed, task, store.shape, out)
        if resumed["fingerprint"] != store.fingerprint:
            raise FtdError(f"--resume: {out} trained on segment cache {resumed['cache_id']}, not {store.cache_id}")
    episodes = sorted(set(store.episode.tolist()))
    train_eps, val_eps = split_episodes(episodes, config.val_fraction)
    train_t, val_t = store.transitions(train_eps), store.transitions(val_eps)
    if len(train_t) == 0:
        raise FtdError(f"{root} has no transitions to train on (episodes of one frame?)")

    model_config = ModelConfig(action_dim=store.actions.shape[1], frame_stack=store.frame_stack,
                               image_size=store.shape[0], k=store.k, token_encoder=config.token_encoder,
                               **config.model)
    torch.manual_seed(config.seed)
    model = FTDModel(model_config).to(device)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.lr, betas=(0.9, 0.999))
    step, history = 0, []
    if resumed is not None:
        model.load_state_dict(resumed["state_dict"])
        optimizer.load_state_dict(resumed["optimizer"])
        for group in optimizer.param_groups:
            group["lr"] = config.lr  # the resumed run's learning rate, not the saved one
        step, history = resumed["step"], resumed["history"]
    rng = np.random.default_rng([config.seed, step])

    def payload() -> dict:
        return {"kind": CHECKPOINT_KIND, "task": task, "image_size": list(store.shape), "step": step,
                "config": asdict(config), "model_config": model_config.to_dict(), "state_dict": model.state_dict(),
                "optimizer": optimizer.state_dict(), "fingerprint": store.fingerprint, "cache_id": store.cache_id,
                "episodes": {"train": train_eps, "val": val_eps}, "history": history}

    start_time = time.perf_counter()
    progress = tqdm(total=config.steps, initial=min(step, config.steps), desc="pretrain-selector", unit="step",
                    disable=config.quiet or None)
    running = {"reward": 0.0, "dynamic": 0.0}
    while step < config.steps:
        t = rng.choice(train_t, size=min(config.batch_size, len(train_t)), replace=len(train_t) < config.batch_size)
        losses = model.losses(store.batch(t, device))
        loss = config.eta2 * losses["reward"] + config.eta3 * losses["dynamic"]
        if not torch.isfinite(loss):
            raise FtdError(f"the loss became {loss.item()} at step {step}; stopped, {out} keeps the last good "
                           f"checkpoint (try a lower --lr)")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        step += 1
        for key in running:
            value = losses[key].item()
            running[key] = 0.9 * running[key] + 0.1 * value if step > 1 else value
        progress.update(1)
        progress.set_postfix(reward=f"{running['reward']:.4f}", dynamic=f"{running['dynamic']:.4f}")
        record = None
        if step % config.eval_every == 0 or step == config.steps:
            record = {"step": step, "train_reward": running["reward"], "train_dynamic": running["dynamic"],
                      "seconds": round(time.perf_counter() - start_time, 1)}
            if len(val_t):
                val = evaluate_losses(model, store, val_t, 64, device)
                record.update(val_reward=val["reward"], val_dynamic=val["dynamic"])
            history.append(record)
        if step % config.save_every == 0 or step == config.steps:
            save_checkpoint(out, payload())
    progress.close()

    metrics = {"task": task, "backend": config.backend, "cache": store.cache_id, "steps": step,
               "wall_seconds_this_run": round(time.perf_counter() - start_time, 1),
               "dataset": {"episodes": len(episodes), "frames": int(len(store.frames)),
                           "train_episodes": len(train_eps), "val_episodes": len(val_eps)},
               "token_encoder": config.token_encoder, "batch_size": config.batch_size, "history": history}
    if len(val_t):
        metrics["validation_focus"] = selector_focus_metrics(model, store, val_t, 64, device)
    save_checkpoint(out, {**payload(), "metrics": metrics})
    run_dir = run_folder(out)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, default=float))
    loss_curve_png(history, run_dir / "losses.png")
    metrics["files"] = [str(out), str(run_dir / "metrics.json"), str(run_dir / "losses.png")]
    if any(not math.isfinite(v) for v in metrics.get("validation_focus", {}).values() if isinstance(v, float)):
        metrics["note"] = "no held-out frame where the segmenter succeeded; selector success undefined"
    return metrics
