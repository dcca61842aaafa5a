"""What a training stage reports, the same way in every stage: its metric rows (``metrics.jsonl``
and TensorBoard event files beside it), the header line it prints first, its progress bar.

One naming scheme across stages (``tensorboard --logdir runs/`` groups them by prefix)::

    train/loss            the loss the optimizer minimized (policy: mean over the logged steps)
    train/<component>     its parts (world model: image, reward, cont, dyn, rep, ...) and
                          train/grad_norm (before clipping), train/lr
    time/steps_per_s      optimizer steps per second since the previous row
    time/step_s           seconds per step since the previous row
    value/<name>          value diagnostics: value_expert, value_policy, return_expert,
                          return_policy, penalty, cos_sim

Each row of ``metrics.jsonl`` also holds ``step`` (optimizer steps done) and ``time`` (seconds
since the process started the stage).
"""

from __future__ import annotations

import json
import time
from collections.abc import Sequence
from pathlib import Path

from tqdm import tqdm

from lpsdata.loader import MixtureEntry
from lpsdata.store import Store


class MetricsWriter:
    """Appends rows to ``<root>/metrics.jsonl`` and writes them as TensorBoard scalars.

    The first row a process writes starts at step ``s``: rows of an earlier, interrupted
    process at steps ``>= s`` (logged after its last checkpoint) are dropped from the jsonl and
    purged from TensorBoard, so a resumed run's metrics read like an uninterrupted run's (a
    row torn by the kill is dropped too)."""

    def __init__(self, root: Path, first_step: int):
        # imported here: it costs ~0.4 s, and most importers of lpstrain.runs never log
        from torch.utils.tensorboard import SummaryWriter

        self.path = Path(root) / "metrics.jsonl"
        if self.path.is_file():
            rows = self.path.read_text().splitlines()
            kept = [line for line in rows if _step(line) < first_step]
            if len(kept) != len(rows):
                tmp = self.path.with_suffix(".jsonl.tmp")
                tmp.write_text("".join(line + "\n" for line in kept))
                tmp.replace(self.path)
        self.tb = SummaryWriter(log_dir=str(root), purge_step=first_step)

    def write(self, row: dict[str, float]) -> None:
        with open(self.path, "a") as f:
            f.write(json.dumps(row) + "\n")
        step = int(row["step"])
        for k, v in row.items():
            if k not in ("step", "time"):
                self.tb.add_scalar(k, v, global_step=step)
        self.tb.flush()

    def close(self) -> None:
        self.tb.close()


def _step(line: str) -> float:
    """The step of a jsonl row; a row torn by a kill counts as after every step (dropped)."""
    try:
        return json.loads(line)["step"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return float("inf")


class StepTimer:
    """Steps per second and seconds per step between two metric rows."""

    def __init__(self) -> None:
        self.t = time.perf_counter()
        self.n = 0

    def tick(self) -> None:
        self.n += 1

    def rates(self) -> dict[str, float]:
        """``time/steps_per_s`` and ``time/step_s`` since the previous call; restarts the count."""
        now = time.perf_counter()
        dt, n = max(now - self.t, 1e-9), max(self.n, 1)
        self.t, self.n = now, 0
        return {"time/steps_per_s": n / dt, "time/step_s": dt / n}


def describe_data(entries: Sequence[MixtureEntry]) -> str:
    """``name: E episodes, F frames`` per dataset of a mixture."""
    parts = []
    for e in entries:
        ds = Store.open(e.store)[e.dataset]
        ends = ds.episode_ends
        eps = range(ds.num_episodes) if e.episodes is None else list(e.episodes)
        frames = sum(int(ends[i]) - (int(ends[i - 1]) if i > 0 else 0) for i in eps)
        parts.append(f"{e.dataset}: {len(eps)} episodes, {frames:,} frames")
    return " + ".join(parts)


def header(stage: str, params: int, device, ranks: int, entries: Sequence[MixtureEntry], start_step: int,
           steps: int, batch_size: int, extra: str = "") -> str:
    """The line every stage prints before its first step."""
    dev = f"{device}" + (f" x {ranks} ranks" if ranks > 1 else "")
    batch = f"batch {batch_size}" + (f" ({batch_size // ranks} per rank)" if ranks > 1 else "")
    count = f"{params / 1e6:.2f}M" if params >= 1e6 else f"{params / 1e3:.1f}k"
    line = (f"{stage}: {count} parameters | {dev} | data {describe_data(entries)} | "
            f"steps {start_step}..{steps} | {batch}")
    return line + (f" | {extra}" if extra else "")


def announce(line: str, enabled: bool = True) -> None:
    if enabled:
        tqdm.write(line)


def progress(stage: str, total: int, initial: int, enabled: bool = True, unit: str = "step") -> tqdm:
    """The progress bar of a stage: optimizer steps (or ``unit``), on the main rank only."""
    return tqdm(total=total, initial=initial, desc=stage, unit=unit, disable=not enabled, dynamic_ncols=True)
