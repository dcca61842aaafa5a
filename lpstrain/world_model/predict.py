"""Open-loop prediction report: how far a world model can imagine held-out episodes.

For windows of each held-out target episode the model filters ``context`` real frames, then imagines
``horizon`` steps from the last posterior with the episode's own actions (normalized robot
actions; or, for a flow-pretrained model without a normalizer, the flow encoder's actions).
Written to ``out_dir``:

* ``open_loop.png``: per window (:func:`lpsdata.viz.open_loop_figure`) three labelled rows:
  ``truth`` (the context frames the model filtered, then the real frames), ``imagined`` and
  ``|error|`` (per-pixel error map with each step's MSE).
* ``open_loop.json``: per-step image MSE (imagined vs real, pixels in [0, 1], at the model's
  image size) and per-step cosine similarity of the imagined feature with the posterior
  feature of the real frames, each averaged over the episodes, plus their means.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F

from lpsdata import viz
from lpsdata.errors import LpsError
from lpsdata.flow import read_flow
from lpsdata.schema import image_key
from lpsdata.stats import Normalizer
from lpstrain.config import ExperimentConfig
from lpstrain.data import target_split
from lpstrain.training import load_checkpoint
from lpstrain.typed_config import from_dict
from lpstrain.world_model.model import WorldModel


@torch.no_grad()
def open_loop(wm: WorldModel, images: dict[str, torch.Tensor], actions: torch.Tensor, context: int) -> dict[str, torch.Tensor]:
    """images {camera: uint8 (B, C+H, h, w, 3)} (every camera of the model), actions (B, C+H, A)
    normalized -> per-sample results of the model's first camera: ``pred`` (B, H, S, S, 3),
    ``real`` (B, H, S, S, 3), ``context`` (B, C, S, S, 3) (the real frames filtered, at the
    model's size S, in [0, 1]), ``mse`` (B, H), ``cosine`` (B, H) (of the features, which
    every camera shapes)."""
    B, L = images[wm.camera].shape[:2]
    horizon = L - context
    if horizon < 1:
        raise LpsError(f"open-loop prediction needs more than {context} frames, got {L}")
    first = torch.zeros(B, L, dtype=torch.bool, device=actions.device)
    first[:, 0] = True
    post = wm.observe(images, actions, first, sample=False)  # the real frames' posteriors
    start = {k: v[:, context - 1] for k, v in post.items()}
    # the action of frame context-1 leads to frame context
    imagined = wm.imagine(start, actions[:, context - 1 : L - 1], sample=False)
    feat_i = wm.feature(imagined)
    feat_p = wm.feature({k: v[:, context:] for k, v in post.items()})
    pred = wm.decode(feat_i).clamp(0, 1).float()
    images = images[wm.camera]
    seen = wm.view(images.reshape(-1, *images.shape[2:]), wm.camera)  # every frame as the model sees it
    seen = seen.permute(0, 2, 3, 1).reshape(B, L, wm.image_size, wm.image_size, 3)
    real, ctx = seen[:, context:], seen[:, :context]
    return {
        "pred": pred,
        "real": real,
        "context": ctx.float(),
        "mse": (pred - real).square().mean((2, 3, 4)),
        "cosine": F.cosine_similarity(feat_i.float(), feat_p.float(), dim=-1),
    }


def _episode_inputs(wm: WorldModel, normalizer: Normalizer | None, checkpoint, ds, episode: int, offset: int, length: int,
                    device, zero_actions: bool = False) -> tuple[dict[str, torch.Tensor], torch.Tensor]:
    start, _ = ds.episode_bounds(episode)
    start += offset
    cam = wm.camera
    images = {c: torch.from_numpy(ds.read(image_key(c), start, start + length))[None].to(device) for c in wm.cameras}
    if normalizer is not None:
        a = torch.from_numpy(ds.read("action", start, start + length)).float()[None].to(device)
        return images, normalizer.normalize(a).clamp(-1, 1)
    if zero_actions:
        return images, torch.zeros(1, length, wm.action_dim, device=device)
    if wm.flow_encoder is None:
        raise LpsError(f"{checkpoint}: the model has neither an action normalizer nor a flow encoder")

    flow = torch.from_numpy(read_flow(ds, cam, start, start + length))[None].to(device)
    return images, wm.flow_action(flow)


def predict_report(
    wm: WorldModel, normalizer: Normalizer | None, ds, episodes: list[int], out_dir: str | Path,
    context: int = 5, horizon: int = 16, max_rows: int = 4, stride: int | None = None, checkpoint: str | Path | None = None,
    zero_actions: bool = False,
) -> dict[str, Any]:
    """Open-loop report over ``episodes`` of dataset ``ds`` (see the module docstring): the
    robot's actions go in through ``normalizer`` (None: a flow-pretrained model's flow does);
    ``checkpoint`` names the model in the report; ``zero_actions``: a model pretrained on video
    alone (``pretrain.action_source=none``) imagines with zero actions.

    Each episode gives windows of ``context + horizon`` frames starting every ``stride`` frames
    (default: ``horizon``), so the report covers the whole episode, not only its start.
    Episodes shorter than one window are skipped (an error if all are)."""
    length = context + horizon
    lengths = ds.episode_lengths
    usable = [e for e in episodes if lengths[e] >= length]
    if not usable:
        raise LpsError(
            f"dataset {ds.name!r}: none of the episodes {episodes[:8]} has {length} frames "
            f"(context {context} + horizon {horizon}); lower --horizon or --context"
        )
    device = wm.device
    stride = stride or horizon
    results = []
    windows = []
    for e in usable:
        for off in range(0, int(lengths[e]) - length + 1, stride):
            images, actions = _episode_inputs(wm, normalizer, checkpoint, ds, e, off, length, device, zero_actions)
            results.append(open_loop(wm, images, actions, context))
            windows.append([e, off])
    mse = torch.cat([r["mse"] for r in results]).mean(0)
    cos = torch.cat([r["cosine"] for r in results]).mean(0)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    picks = sorted({int(i) for i in np.linspace(0, len(results) - 1, min(max_rows, len(results))).round()})

    def u8(x: torch.Tensor) -> np.ndarray:
        return (x.clamp(0, 1) * 255).round().to(torch.uint8).cpu().numpy()

    blocks = []
    for i in picks:
        r, (e, off) = results[i], windows[i]
        title = f"{ds.name}: episode {e}, frames {off}..{off + length - 1}"
        blocks.append(viz.open_loop_figure(u8(r["context"][0]), u8(r["real"][0]), u8(r["pred"][0]), title))
    viz.write_image(viz.vstack(blocks, gap=10), out / "open_loop.png")
    report = {
        "checkpoint": str(checkpoint),
        "dataset": ds.name,
        "episodes": usable,
        "windows": windows,
        "context": context,
        "horizon": horizon,
        "image_size": wm.image_size,
        "mse_per_step": [round(float(x), 6) for x in mse],
        "cosine_per_step": [round(float(x), 6) for x in cos],
        "mse_mean": float(mse.mean()),
        "cosine_mean": float(cos.mean()),
        "grid": {"file": "open_loop.png", "rows": "truth (context, then real), imagined, |error| per window", "windows": [windows[i] for i in picks]},
    }
    (out / "open_loop.json").write_text(json.dumps(report, indent=2))
    return report


def predict_from_run(path: str | Path, out_dir: str | Path | None = None, context: int = 5, horizon: int = 16,
                     episodes: int | None = None, device: str = "auto", cfg=None, stride: int | None = None) -> dict[str, Any]:
    """``lps wm predict``: load the world model at ``path`` and report on the target episodes
    its run's config (or ``cfg``) did not train on: the held-out ones and those past
    ``data.target_episodes``."""
    loaded = load_checkpoint(path, "world_model", device)
    if cfg is None:
        cfg = from_dict(ExperimentConfig, loaded.config, str(loaded.checkpoint / "config.json"))
    ds, train, _ = target_split(cfg)
    trained = set(train)
    held = [e for e in range(ds.num_episodes) if e not in trained]  # held out, or past data.target_episodes
    if not held:
        raise LpsError(f"every episode of {ds.name!r} was trained on: no episode to predict (set data.heldout_episodes, "
                       "or data.target_episodes below the dataset's episodes)")
    if episodes is not None:
        held = held[:episodes]
    out = Path(out_dir) if out_dir is not None else loaded.checkpoint.parent.parent / "predict"
    return predict_report(loaded.model, loaded.normalizer, ds, held, out, context, horizon, stride=stride,
                          checkpoint=loaded.checkpoint, zero_actions=loaded.meta.get("action_source") == "none")
