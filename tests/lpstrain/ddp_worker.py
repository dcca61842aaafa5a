"""Run by ``torch.distributed.run`` in test_ddp: ``lps train ARGS...`` on every rank, then each
rank writes the weights it ended each stage with to ``<out>/rank<R>_<stage>.safetensors``.

``--crash-at K`` makes rank 1's policy raise in its K-th loss computation (a rank dying mid-stage).
"""

from __future__ import annotations

import os
import sys

import torch
from safetensors.torch import save_file

from lpstrain.policy import train as policy_train
from lpstrain.runs import module_state
from lpstrain.value import train as value_train
from lpstrain.world_model import train as wm_train

made: dict[str, torch.nn.Module] = {}


def record(owner, name: str, stage: str) -> None:
    """Keep the modules ``owner.<name>`` builds, by stage (the trained module of each stage)."""
    cls = getattr(owner, name)

    class Recorded(cls):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            key = stage(self) if callable(stage) else stage
            made[key] = self

    Recorded.__name__ = cls.__name__
    setattr(owner, name, Recorded)


def main() -> None:
    out, *args = sys.argv[1:]
    crash_at = None
    if args[:1] == ["--crash-at"]:
        crash_at, args = int(args[1]), args[2:]
    rank = int(os.environ["RANK"])
    record(wm_train, "WorldModel", lambda m: "pretrain" if m.flow_encoder is not None else "finetune")
    record(policy_train, "DiffusionPolicy", "policy")
    record(value_train, "RobustValue", "value")
    if crash_at is not None and rank == 1:
        calls = {"n": 0}
        loss = policy_train.DiffusionPolicy.compute_loss

        def crashing(self, *a, **k):
            calls["n"] += 1
            if calls["n"] == crash_at:
                raise RuntimeError(f"rank 1 dies at step {crash_at}")
            return loss(self, *a, **k)

        policy_train.DiffusionPolicy.compute_loss = crashing
    torch.set_num_threads(1)
    from cli.main import app

    app(["train", *args], standalone_mode=False)
    for stage, m in made.items():
        if stage in ("pretrain", "finetune"):
            modules = m.named_modules_for_checkpoint()
        else:
            modules = {"model": m} if stage == "policy" else {"value": m.value, "target": m.target}
        save_file(module_state(modules), os.path.join(out, f"rank{rank}_{stage}.safetensors"))


if __name__ == "__main__":
    main()
