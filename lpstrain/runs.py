"""Run directories, checkpoints, metrics, seeding and devices: the infrastructure every stage
shares, written once.

A run directory (``runs/<experiment>/<stage>/``)::

    config.json                 resolved manifest, written before step 0, never rewritten
    lock                        held (flock) by the process training the run; holds its pid
    metrics.jsonl               one JSON object per logged step (names: lpstrain.metrics)
    events.out.tfevents.*       the same rows for TensorBoard (``tensorboard --logdir runs/``)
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

A run is what its ``config.json`` says: a resumed or reused run whose settings differ (those of
:func:`lpstrain.config.stage_keys`) is an error naming the keys, unless the caller runs inside
:func:`replace_changed_runs` (``lps train --force``), which moves the old directory aside and
starts again. Every file read back is verified: a damaged or non-finite checkpoint is an error
naming the file, and a resume falls back to the newest checkpoint that loads whole.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import random
import shutil
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file, save

from lpsdata.errors import LpsError
from lpstrain.config import config_differences
from lpstrain.metrics import MetricsWriter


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


def write_safetensors(path: Path, tensors: dict[str, torch.Tensor], metadata: dict[str, str] | None = None) -> None:
    """``tensors`` as a safetensors file, with the permissions of any file this process writes
    (``save_file`` makes its files owner-only)."""
    Path(path).write_bytes(save(tensors, metadata=metadata))


def read_safetensors(path: Path) -> dict[str, torch.Tensor]:
    """Every tensor of a safetensors file; a missing, empty, truncated or otherwise damaged file
    is an error naming it."""
    path = Path(path)
    if not path.is_file():
        raise LpsError(f"{path}: no such checkpoint file")
    if path.stat().st_size == 0:
        raise LpsError(f"{path}: the checkpoint file is empty (0 bytes)")
    try:
        return load_file(str(path))
    except (SafetensorError, OSError, ValueError, RuntimeError) as e:
        reason = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise LpsError(f"{path}: damaged checkpoint file ({reason})") from None


def read_json(path: Path) -> Any:
    """A JSON file of a run; a missing or damaged one is an error naming it."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LpsError(f"{path}: no such file") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise LpsError(f"{path}: damaged JSON file ({str(e).splitlines()[0]})") from None


def save_state(path_stem: Path, state: Any) -> None:
    """A nested state (optimizer state_dict, RNG states) as ``<stem>.safetensors`` + ``<stem>.json``."""
    tensors: dict[str, torch.Tensor] = {}
    skel = _flatten_state("s", state, tensors)
    write_safetensors(Path(str(path_stem) + ".safetensors"), tensors)
    Path(str(path_stem) + ".json").write_text(json.dumps(skel))


def load_state(path_stem: Path) -> Any:
    tensors = read_safetensors(Path(str(path_stem) + ".safetensors"))
    skel = read_json(Path(str(path_stem) + ".json"))
    try:
        return _unflatten_state(skel, tensors)
    except (KeyError, TypeError, AttributeError) as e:
        raise LpsError(f"{path_stem}.json: damaged state file (no tensor {e})") from None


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
    write_safetensors(path, module_state(modules), metadata=metadata)


def read_weights(path: Path) -> dict[str, torch.Tensor]:
    """The tensors of ``model.safetensors``, verified: a damaged file or a NaN / inf value (a
    diverged or overwritten model) is an error naming the file and the tensor."""
    flat = read_safetensors(path)
    for k, v in flat.items():
        if v.is_floating_point() and not bool(torch.isfinite(v).all()):
            bad = int((~torch.isfinite(v)).sum())
            raise LpsError(f"{path}: {bad} non-finite value(s) in {k}: the weights are damaged or training diverged")
    return flat


def load_weights(path: Path, modules: dict[str, torch.nn.Module], strict: bool = True) -> list[str]:
    """Load ``model.safetensors`` into ``modules`` (by name prefix). Returns the checkpoint's
    module names that were not asked for (e.g. the flow encoder when finetuning)."""
    return _load_groups(path, read_weights(path), modules, strict)


def _load_groups(path: Path, flat: dict[str, torch.Tensor], modules: dict[str, torch.nn.Module],
                 strict: bool = True) -> list[str]:
    groups: dict[str, dict[str, torch.Tensor]] = {}
    for k, v in flat.items():
        name, rest = k.split(".", 1) if "." in k else (k, "")
        groups.setdefault(name, {})[rest] = v
    for name, m in modules.items():
        if name not in groups:
            raise LpsError(f"{path}: checkpoint has no module {name!r} (it has {sorted(groups)})")
        try:
            m.load_state_dict(groups[name], strict=strict)
        except RuntimeError as e:
            first = str(e).splitlines()[0]
            detail = next((ln.strip() for ln in str(e).splitlines()[1:] if ln.strip()), "")
            raise LpsError(f"{path}: module {name!r} does not fit this model ({first} {detail})".rstrip()) from None
    return sorted(set(groups) - set(modules))


_REPLACE_CHANGED = {"on": False}


def check_link(link: Path) -> None:
    """A real directory where the symlink ``link`` (``checkpoints/last``, ``checkpoints/selected``)
    belongs is an error naming it: a copy of the run made without keeping its links (``cp -r``)
    has turned the link into a copy of its checkpoint."""
    link = Path(link)
    if link.is_dir() and not link.is_symlink():
        raise LpsError(f"{link} is a directory, not a link to a checkpoint: the run was copied without keeping "
                       "its links (cp -r). Copy runs with `cp -a` (Python: shutil.copytree(..., symlinks=True)), "
                       f"or remove {link} and run the stage again")


def point_link(link: Path, target: str) -> None:
    """Point the symlink ``link`` at ``target`` (a name beside it), atomically (:func:`check_link`
    first)."""
    link = Path(link)
    check_link(link)
    tmp = link.parent / f".{link.name}-tmp"
    if tmp.is_symlink() or tmp.exists():
        tmp.unlink()
    tmp.symlink_to(target)
    os.replace(tmp, link)


@contextlib.contextmanager
def replace_changed_runs() -> Iterator[None]:
    """Inside this block (``lps train --force``) a run directory made with other settings is
    moved aside to ``<dir>.replaced-<time>`` and its stage starts again, instead of an error."""
    old = _REPLACE_CHANGED["on"]
    _REPLACE_CHANGED["on"] = True
    try:
        yield
    finally:
        _REPLACE_CHANGED["on"] = old


def replacing_changed_runs() -> bool:
    """Whether this process is inside :func:`replace_changed_runs` (for the processes it starts)."""
    return _REPLACE_CHANGED["on"]


def _warn(message: str) -> None:
    print(f"warning: {message}", file=sys.stderr, flush=True)


def _describe(diffs: list[tuple[str, Any, Any]], limit: int = 6) -> str:
    def show(v: Any) -> str:
        return "(unset)" if v is None else json.dumps(v) if not isinstance(v, str) else v

    parts = [f"{k} {show(a)} -> {show(b)}" for k, a, b in diffs[:limit]]
    if len(diffs) > limit:
        parts.append(f"and {len(diffs) - limit} more")
    return ", ".join(parts)


# the run locks this process holds, by run directory: a stage re-run in the same process (after
# an error) takes its own lock over
_HELD_LOCKS: dict[str, int] = {}


# ---------------------------------------------------------------------------- run directory
def checkpoint_name(step: int) -> str:
    """The directory name of checkpoint ``step`` under ``checkpoints/`` (zero-padded, so that
    names sort by step)."""
    return f"{step:08d}"


class Run:
    """A stage's run directory: config, metrics, checkpoints, resume.

    ``config`` (the resolved config) and ``stage`` make the run check what it was made with:
    when ``config.json`` exists its settings of ``stage`` (:func:`lpstrain.config.stage_keys`;
    every key without a stage) must equal ``config``'s, for a finished run that is reused as for
    one that resumes. A difference is an error naming the keys (old -> new), or, inside
    :func:`replace_changed_runs`, the old directory is moved aside and the run starts again."""

    def __init__(self, root: str | Path, is_main: bool = True, *, config: dict[str, Any] | None = None,
                 stage: str | None = None):
        self.root = Path(root)
        self.is_main = is_main  # under DDP only rank 0 writes
        self.ckpt_dir = self.root / "checkpoints"
        self.stage = stage
        self._t0 = time.time()
        self._lock_fd: int | None = None
        self._lock_key = ""
        self._metrics: MetricsWriter | None = None  # opened by the first log()
        if config is not None:
            self.check_config(config)

    @property
    def done(self) -> bool:
        return (self.root / "done").is_file()

    # ------------------------------------------------------------------ config
    def check_config(self, config: dict[str, Any]) -> None:
        """Compare ``config`` with the run's ``config.json`` (when there is one): see the class."""
        path = self.root / "config.json"
        if not path.is_file():
            return
        old = read_json(path)
        if not isinstance(old, dict):
            raise LpsError(f"{path}: damaged JSON file (not a mapping)")
        diffs = config_differences(old, config, self.stage)
        if not diffs:
            return
        run = f"the {self.stage} stage" if self.stage else "this run"
        what = f"{run} in {self.root} was made with other settings: {_describe(diffs)}"
        if not _REPLACE_CHANGED["on"]:
            raise LpsError(f"{what}; use another name=, or --force to move that run aside and train again")
        if self.is_main:
            self._lock()  # never move a run another process is training
            aside = self._aside_name()
            os.replace(self.root, aside)
            self._unlock()
            _warn(f"{what}; moved it to {aside} and starting again (--force)")

    def _aside_name(self) -> Path:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        aside = self.root.with_name(f"{self.root.name}.replaced-{stamp}")
        n = 1
        while aside.exists():
            aside = self.root.with_name(f"{self.root.name}.replaced-{stamp}-{n}")
            n += 1
        return aside

    # ------------------------------------------------------------------ lock
    def _lock(self) -> None:
        """Take the run's lock (``lock``, flock'ed, holding our pid); refuse if another live
        process holds it. A lock left by a dead process is free (the kernel dropped it)."""
        if self._lock_fd is not None:
            return
        key = self._lock_key = str(self.root.resolve())
        if key in _HELD_LOCKS:
            self._lock_fd = _HELD_LOCKS[key]
            return
        path = self.root / "lock"
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise LpsError(f"{self.root}: the run is in use by process {holder} (lock {path}); "
                           "wait for it to finish or stop it") from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self._lock_fd = _HELD_LOCKS[key] = fd

    def _unlock(self) -> None:
        fd, self._lock_fd = self._lock_fd, None
        if fd is None or _HELD_LOCKS.get(self._lock_key) != fd:
            return  # not held, or already released by another Run of this process
        del _HELD_LOCKS[self._lock_key]
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)

    def start(self, config: dict[str, Any]) -> None:
        """Create the directory, take its lock, and write ``config.json`` before step 0; a run
        that has one keeps it (it is compared with ``config``, never rewritten)."""
        if not self.is_main:
            return
        if self.root.exists() and not self.root.is_dir():
            raise LpsError(f"{self.root}: the run directory is a file")
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock()
        if (self.root / "config.json").is_file():
            self.check_config(config)
            if (self.root / "config.json").is_file():
                return
            self.root.mkdir(parents=True, exist_ok=True)  # moved aside (--force): a fresh run
            self._lock()
        tmp = self.root / "config.json.tmp"
        tmp.write_text(json.dumps(config, indent=2))
        tmp.replace(self.root / "config.json")

    def log(self, step: int, metrics: dict[str, float] | None = None, **more: float) -> None:
        """One row of metrics (names as in :mod:`lpstrain.metrics`) to ``metrics.jsonl`` and
        the TensorBoard event file beside it; rank 0 only."""
        if not self.is_main:
            return
        if self._metrics is None:
            self._metrics = MetricsWriter(self.root, first_step=step)
        row: dict[str, float] = {"step": step, "time": round(time.time() - self._t0, 3)}
        row.update({k: float(v) for k, v in {**(metrics or {}), **more}.items()})
        self._metrics.write(row)

    def last_checkpoint(self) -> Path | None:
        last = self.ckpt_dir / "last"
        if last.is_symlink() or last.exists():
            target = last.resolve()
            if (target / "model.safetensors").is_file():
                return target
        return None

    def checkpoints(self) -> list[Path]:
        """Checkpoint directories (``<step>``, whole once renamed into place), ``last``'s first,
        then the others newest first."""
        found = sorted((p for p in self.ckpt_dir.glob("[0-9]" * 8) if p.is_dir()), reverse=True)
        last = self.last_checkpoint()
        return list(dict.fromkeys([*([last] if last else []), *(p.resolve() for p in found)]))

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
        check_link(self.ckpt_dir / "last")  # before anything is written
        self.ckpt_dir.mkdir(parents=True, exist_ok=True)
        final = self.ckpt_dir / checkpoint_name(step)
        tmp = self.ckpt_dir / f".tmp-{checkpoint_name(step)}"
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
        point_link(self.ckpt_dir / "last", final.name)
        return final

    def restore(
        self,
        modules: dict[str, torch.nn.Module],
        optimizers: dict[str, torch.optim.Optimizer] | None = None,
        ckpt: Path | None = None,
    ) -> tuple[int, dict[str, Any] | None]:
        """Load the last checkpoint (weights, optimizers, RNG). Returns (step, extra_state);
        (0, None) when there is none. Every file is read and verified before anything is
        loaded; a damaged checkpoint is passed over, with a warning, for the newest one before
        it that is whole. ``ckpt`` names the one checkpoint to load (no fallback)."""
        candidates = [Path(ckpt)] if ckpt is not None else self.checkpoints()
        if not candidates:
            return 0, None
        errors = []
        for c in candidates:
            try:
                state = _read_training_state(c, list(optimizers or {}))
            except LpsError as e:
                if ckpt is not None:
                    raise
                errors.append(str(e))
                _warn(f"cannot resume from checkpoint {c.name}: {e}")
                continue
            if errors:
                _warn(f"resuming {self.root} from checkpoint {c.name}, the newest one that loads")
            _load_groups(c / "model.safetensors", state["weights"], modules)
            for name, opt in (optimizers or {}).items():
                try:
                    opt.load_state_dict(state["optimizers"][name])
                except (ValueError, KeyError, RuntimeError) as e:
                    raise LpsError(f"{c / 'training_state'}: optimizer {name!r} does not fit this model ({e})") from None
            try:
                set_rng_state(state["rng"])
            except (KeyError, IndexError, TypeError, ValueError, RuntimeError) as e:
                raise LpsError(f"{c / 'training_state' / 'rng.json'}: damaged RNG state ({e})") from None
            return state["step"], state["extra"]
        raise LpsError(f"{self.root}: no checkpoint can be resumed ({len(errors)} damaged; newest: {errors[0]}); "
                       "move the run directory away to train again")

    def finish(self) -> None:
        if self._metrics is not None:
            self._metrics.close()
            self._metrics = None
        if self.is_main:
            tmp = self.root / "done.tmp"
            tmp.write_text(json.dumps({"finished": time.strftime("%Y-%m-%dT%H:%M:%S")}))
            tmp.replace(self.root / "done")
            self._unlock()


def _read_training_state(ckpt: Path, optimizers: list[str]) -> dict[str, Any]:
    """Everything a resume loads from checkpoint ``ckpt``, read and verified."""
    ts = ckpt / "training_state"
    state = read_json(ts / "state.json")
    if not isinstance(state, dict) or not isinstance(state.get("step"), int):
        raise LpsError(f"{ts / 'state.json'}: damaged state file (no step)")
    return {
        "weights": read_weights(ckpt / "model.safetensors"),
        "optimizers": {name: load_state(ts / f"optimizer_{name}") for name in optimizers},
        "rng": load_state(ts / "rng"),
        "extra": load_state(ts / "extra") if (ts / "extra.json").is_file() else None,
        "step": int(state["step"]),
    }


def read_checkpoint_json(ckpt: Path, name: str) -> dict[str, Any]:
    p = Path(ckpt) / name
    if not p.is_file():
        raise LpsError(f"{ckpt}: checkpoint has no {name}")
    return read_json(p)


def find_checkpoint(path: str | Path) -> Path:
    """A checkpoint directory from a run directory (its ``selected`` checkpoint when
    :mod:`lpstrain.policy.select` chose one, else ``last``), a ``checkpoints`` directory or a
    checkpoint directory itself."""
    p = Path(path)
    cands = [p, p / "checkpoints" / "selected", p / "checkpoints" / "last", p / "selected", p / "last"]
    if p.name.isdigit():  # a step as typed (checkpoints/6000): its directory is zero-padded
        cands.append(p.with_name(checkpoint_name(int(p.name))))
    for cand in cands:
        if (cand / "model.safetensors").is_file():
            return cand.resolve()
    kept = sorted({d.name for parent in (p, p / "checkpoints", p.parent) if parent.is_dir()
                   for d in parent.iterdir() if (d / "model.safetensors").is_file()})
    seeds = sorted(d.name for d in p.glob("seed*") if (d / "checkpoints").is_dir()) if p.is_dir() else []
    hint = (f"; checkpoints there: {', '.join(kept)}" if kept else
            f"; a grid's run: one directory per training seed there ({', '.join(seeds)})" if seeds else "")
    raise LpsError(f"{p}: no checkpoint found (expected a run directory with checkpoints/last, "
                   f"a checkpoints directory or a checkpoint){hint}")


def cached_result(f: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    """The result kept in ``f`` (by :func:`keep_result`) when it was computed under ``key``; a
    missing or unreadable file is no result (it is computed again)."""
    try:
        old = read_json(f)
    except LpsError:
        return None
    return old["result"] if isinstance(old, dict) and old.get("key") == key and "result" in old else None


def keep_result(f: Path, key: dict[str, Any], result: dict[str, Any], sources: dict[str, Any] | None = None) -> None:
    """Keep ``result`` in ``f`` (atomically) with the ``key`` it was computed under and, for the
    reader, the ``sources`` it came from (checkpoint paths: not part of the key, so a copied or
    moved run reuses it)."""
    f = Path(f)
    f.parent.mkdir(parents=True, exist_ok=True)
    tmp = f.with_name(f".{f.stem}.tmp")
    tmp.write_text(json.dumps({"key": key, **({"sources": sources} if sources else {}), "result": result}, indent=2))
    tmp.replace(f)


_DIGESTS: dict[tuple[str, int, int], str] = {}


def checkpoint_digest(ckpt: str | Path) -> str:
    """SHA-256 of what loading a checkpoint reads (its weights, config, stats and meta; not its
    training state): the same for a run copied or moved elsewhere, different for any other
    checkpoint. Remembered per file state (path, size, modification time) in this process."""
    files = sorted(f for f in Path(ckpt).iterdir() if f.is_file() and not f.name.startswith("."))
    if not any(f.name == "model.safetensors" for f in files):
        raise LpsError(f"{ckpt}: not a checkpoint (no model.safetensors)")
    h = hashlib.sha256()
    for f in files:
        st = f.stat()
        state = (str(f.resolve()), st.st_size, st.st_mtime_ns)
        if state not in _DIGESTS:
            fh = hashlib.sha256()
            with f.open("rb") as src:
                for block in iter(lambda: src.read(1 << 20), b""):
                    fh.update(block)
            _DIGESTS[state] = fh.hexdigest()
        h.update(f"{f.name}\0{_DIGESTS[state]}\n".encode())
    return h.hexdigest()
