"""Run directories, checkpoints, metrics, seeding and devices: the infrastructure every stage
shares, written once.

A run directory (``runs/<experiment>/<stage>/``)::

    config.json                 resolved manifest, written before step 0
    metrics.jsonl               one JSON object per logged step
    checkpoints/<step>/
        model.safetensors       weights of every module, keys "<module>.<param>"
        config.json             the run's config (the checkpoint stands alone)
        stats.json              normalization statistics the model was trained with
        meta.json               anything else the stage needs to rebuild its model
        training_state/
            optimizer.safetensors + optimizer.json   per optimizer, tensors + the rest
            rng.safetensors + rng.json                torch / cuda / numpy / python RNGs
            state.json                                step and stage counters
    checkpoints/last            symlink to the newest complete checkpoint
    done                        written last, when the stage finished

A checkpoint is written into a temporary directory and renamed into place, then ``last`` is
moved: a kill at any moment leaves the previous checkpoint usable. No pickles anywhere.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from lpsdata.errors import LpsError


# ---------------------------------------------------------------------------- seeding / device
def seed_everything(seed: int) -> None:
    """Seed python, numpy and torch (CPU and CUDA)."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def resolve_device(name: str = "auto") -> torch.device:
    """``auto`` -> cuda when available, else cpu; an unavailable cuda is an error."""
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(name)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise LpsError(f"device {name!r} requested but CUDA is not available on this machine")
    return dev


def autocast(device: torch.device, enabled: bool):
    """bfloat16 autocast on CUDA when enabled; a no-op context on the CPU."""
    if enabled and device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.bfloat16)
    return torch.autocast("cpu", enabled=False)


# ---------------------------------------------------------------------------- tensors <-> files
def _flatten_state(prefix: str, obj: Any, tensors: dict[str, torch.Tensor]) -> Any:
    """Move every tensor of a nested state into ``tensors``; return the JSON skeleton."""
    if isinstance(obj, torch.Tensor):
        key = prefix
        tensors[key] = obj.detach().cpu().contiguous().clone()
        return {"__tensor__": key}
    if isinstance(obj, dict):
        return {"__dict__": [[_key_json(k), _flatten_state(f"{prefix}.{k}", v, tensors)] for k, v in obj.items()]}
    if isinstance(obj, (list, tuple)):
        return {"__list__": [_flatten_state(f"{prefix}.{i}", v, tensors) for i, v in enumerate(obj)], "tuple": isinstance(obj, tuple)}
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.floating,)):
        return float(obj)
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    raise TypeError(f"cannot store {type(obj).__name__} in a checkpoint")


def _key_json(k: Any) -> Any:
    return k if isinstance(k, (str, int)) else str(k)


def _unflatten_state(skel: Any, tensors: dict[str, torch.Tensor]) -> Any:
    if isinstance(skel, dict):
        if "__tensor__" in skel:
            return tensors[skel["__tensor__"]]
        if "__dict__" in skel:
            return {k: _unflatten_state(v, tensors) for k, v in skel["__dict__"]}
        if "__list__" in skel:
            items = [_unflatten_state(v, tensors) for v in skel["__list__"]]
            return tuple(items) if skel.get("tuple") else items
    return skel


def save_state(path_stem: Path, state: Any) -> None:
    """A nested state (optimizer state_dict, RNG states) as ``<stem>.safetensors`` + ``<stem>.json``."""
    tensors: dict[str, torch.Tensor] = {}
    skel = _flatten_state("s", state, tensors)
    save_file(tensors, str(path_stem) + ".safetensors")
    Path(str(path_stem) + ".json").write_text(json.dumps(skel))


def load_state(path_stem: Path) -> Any:
    tensors = load_file(str(path_stem) + ".safetensors")
    skel = json.loads(Path(str(path_stem) + ".json").read_text())
    return _unflatten_state(skel, tensors)


def rng_state() -> dict[str, Any]:
    np_state = np.random.get_state()
    py_state = random.getstate()
    state = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), int(np_state[2]), int(np_state[3]), float(np_state[4])],
        "python": [py_state[0], list(py_state[1]), py_state[2]],
    }
    if torch.cuda.is_available():
        state["cuda"] = [s for s in torch.cuda.get_rng_state_all()]
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state((n[0], n[1].numpy().astype(np.uint32), n[2], n[3], n[4]))
    p = state["python"]
    random.setstate((p[0], tuple(p[1]), p[2]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(list(state["cuda"]))


def module_state(modules: dict[str, torch.nn.Module]) -> dict[str, torch.Tensor]:
    out = {}
    for name, m in modules.items():
        for k, v in m.state_dict().items():
            out[f"{name}.{k}"] = v.detach().cpu().contiguous().clone()
    return out


def save_weights(path: Path, modules: dict[str, torch.nn.Module], metadata: dict[str, str] | None = None) -> None:
    save_file(module_state(modules), str(path), metadata=metadata)


def load_weights(path: Path, modules: dict[str, torch.nn.Module], strict: bool = True) -> list[str]:
    """Load ``model.safetensors`` into ``modules`` (by name prefix). Returns the checkpoint's
    module names that were not asked for (e.g. the flow encoder when finetuning)."""
    if not Path(path).is_file():
        raise LpsError(f"{path}: no such checkpoint file")
    flat = load_file(str(path))
    groups: dict[str, dict[str, torch.Tensor]] = {}
    for k, v in flat.items():
        name, rest = k.split(".", 1)
        groups.setdefault(name, {})[rest] = v
    for name, m in modules.items():
        if name not in groups:
            raise LpsError(f"{path}: checkpoint has no module {name!r} (it has {sorted(groups)})")
        m.load_state_dict(groups[name], strict=strict)
    return sorted(set(groups) - set(modules))


# ---------------------------------------------------------------------------- run directory
class Run:
    """A stage's run directory: config, metrics, checkpoints, resume."""

    def __init__(self, root: str | Path, is_main: bool = True):
        self.root = Path(root)
        self.is_main = is_main  # under DDP only rank 0 writes
        self.ckpt_dir = self.root / "checkpoints"
        self._t0 = time.time()

    @property
    def done(self) -> bool:
        return (self.root / "done").is_file()

    def start(self, config: dict[str, Any]) -> None:
        """Create the directory and write ``config.json`` (before step 0)."""
        if not self.is_main:
            return
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / "config.json.tmp"
        tmp.write_text(json.dumps(config, indent=2))
        tmp.replace(self.root / "config.json")

    def log(self, step: int, **metrics: float) -> None:
        if not self.is_main:
            return
        row = {"step": step, "time": round(time.time() - self._t0, 3)}
        row.update({k: float(v) for k, v in metrics.items()})
        with open(self.root / "metrics.jsonl", "a") as f:
            f.write(json.dumps(row) + "\n")

    def last_checkpoint(self) -> Path | None:
        last = self.ckpt_dir / "last"
        if last.is_symlink() or last.exists():
            target = last.resolve()
            if (target / "model.safetensors").is_file():
                return target
        return None

    def save(
        self,
        step: int,
        modules: dict[str, torch.nn.Module],
        optimizers: dict[str, torch.optim.Optimizer] | None = None,
        config: dict[str, Any] | None = None,
        stats: dict[str, Any] | None = None,
        meta: dict[str, Any] | None = None,
        extra_state: dict[str, Any] | None = None,
    ) -> Path | None:
        """Write checkpoint ``step`` whole, then point ``last`` at it."""
        if not self.is_main:
            return None
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        final = self.ckpt_dir / f"{step:08d}"
        tmp = self.ckpt_dir / f".tmp-{step:08d}"
        if tmp.exists():
            shutil.rmtree(tmp)
        (tmp / "training_state").mkdir(parents=True)
        save_weights(tmp / "model.safetensors", modules)
        (tmp / "config.json").write_text(json.dumps(config or {}, indent=2))
        (tmp / "stats.json").write_text(json.dumps(stats or {}, indent=2))
        (tmp / "meta.json").write_text(json.dumps(meta or {}, indent=2))
        for name, opt in (optimizers or {}).items():
            save_state(tmp / "training_state" / f"optimizer_{name}", opt.state_dict())
        save_state(tmp / "training_state" / "rng", rng_state())
        if extra_state:
            save_state(tmp / "training_state" / "extra", extra_state)
        (tmp / "training_state" / "state.json").write_text(json.dumps({"step": step}))
        if final.exists():
            shutil.rmtree(final)
        os.replace(tmp, final)
        link_tmp = self.ckpt_dir / ".last-tmp"
        if link_tmp.is_symlink() or link_tmp.exists():
            link_tmp.unlink()
        link_tmp.symlink_to(final.name)
        os.replace(link_tmp, self.ckpt_dir / "last")
        return final

    def restore(
        self,
        modules: dict[str, torch.nn.Module],
        optimizers: dict[str, torch.optim.Optimizer] | None = None,
        ckpt: Path | None = None,
    ) -> tuple[int, dict[str, Any] | None]:
        """Load the last checkpoint (weights, optimizers, RNG). Returns (step, extra_state);
        (0, None) when there is none."""
        ckpt = ckpt or self.last_checkpoint()
        if ckpt is None:
            return 0, None
        load_weights(ckpt / "model.safetensors", modules)
        ts = ckpt / "training_state"
        for name, opt in (optimizers or {}).items():
            opt.load_state_dict(load_state(ts / f"optimizer_{name}"))
        set_rng_state(load_state(ts / "rng"))
        extra = load_state(ts / "extra") if (ts / "extra.json").is_file() else None
        step = json.loads((ts / "state.json").read_text())["step"]
        return int(step), extra

    def finish(self) -> None:
        if self.is_main:
            (self.root / "done").write_text(json.dumps({"finished": time.strftime("%Y-%m-%dT%H:%M:%S")}))


def read_checkpoint_json(ckpt: Path, name: str) -> dict[str, Any]:
    p = Path(ckpt) / name
    if not p.is_file():
        raise LpsError(f"{ckpt}: checkpoint has no {name}")
    return json.loads(p.read_text())


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory from a run directory (its ``selected`` checkpoint when
    :mod:`lpstrain.policy.select` chose one, else ``last``), a ``checkpoints`` directory or a
    checkpoint directory itself."""
    p = Path(path)
    for cand in (p, p / "checkpoints" / "selected", p / "checkpoints" / "last", p / "selected", p / "last"):
        if (cand / "model.safetensors").is_file():
            return cand.resolve()
    raise LpsError(f"{p}: no checkpoint found (expected a run directory with checkpoints/last)")
