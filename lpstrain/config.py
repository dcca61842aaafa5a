"""Typed experiment configs: YAML manifests validated against dataclasses, presets, and
``key=value`` overrides from the command line.

Resolution order (later wins): dataclass defaults -> the preset's values (``tiny``, ``small``,
``paper``) -> the manifest -> command-line overrides. An unknown key or a value of the wrong
type is an :class:`LpsError` that names the key and where it came from (the manifest file or
the command line). The resolved config is what every stage writes to ``config.json`` before
its first step.

Each stage owns its section's dataclass (``lpstrain/<stage>/config.py``) and its presets;
this module holds the top level, the manifest's resolution and what identifies a run. The
generic dict/override-to-dataclass machinery is :mod:`lpstrain.typed_config`.
"""

from __future__ import annotations

import copy
import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import yaml

from lpsdata.errors import LpsError
from lpstrain.policy.config import PolicyConfig
from lpstrain.policy.config import PRESETS as POLICY_PRESETS
from lpstrain.ranges import dir_name, non_negative, path_text, path_values, positive
from lpstrain.typed_config import deep_update, from_dict, parse_overrides
from lpstrain.value.config import PRESETS as VALUE_PRESETS
from lpstrain.value.config import EvalConfig, ValueConfig
from lpstrain.world_model.config import PRESETS as WM_PRESETS
from lpstrain.world_model.config import FinetuneConfig, PretrainConfig, WorldModelConfig

PRESET_NAMES = ("tiny", "small", "paper")


@dataclass
class MixtureItem:
    """One dataset of a mixture."""

    dataset: str
    """Dataset name in the store."""
    weight: float = 1.0
    """Relative sampling weight."""
    store: str | None = None
    """Store holding the dataset (default: the experiment's ``store``)."""
    episodes: int | None = None
    """Use only the first N episodes (``None``: all)."""

    def __post_init__(self) -> None:
        positive(self, "weight", "episodes")
        path_text(self, "store")


@dataclass
class DataConfig:
    """Which data each stage reads."""

    pretrain: list[MixtureItem] = field(default_factory=list)
    """World-model pretraining mixture (any embodiment; needs flow)."""
    target: str | None = None
    """The target robot's dataset (policy, finetune, value)."""
    target_store: str | None = None
    """Store of the target dataset (default: the experiment's ``store``)."""
    target_episodes: int | None = None
    """Train on the first N episodes of the target dataset (``None``: all but the held-out ones)."""
    heldout_episodes: int = 0
    """The last K target episodes are never trained on (open-loop prediction reports use them)."""
    camera: str = "agentview"
    """Camera the world model sees (and whose flow is its pretraining action). For grasping, a
    wrist camera lets it see whether the object is between the fingers, which a small agentview
    image does not (the Lift manifests use ``robot0_eye_in_hand``; ``lift_sim_cpu.yaml`` says why)."""
    extra_cameras: list[str] = field(default_factory=list)
    """Further cameras of the target dataset that the finetuned world model sees beside
    ``camera`` (e.g. the wrist camera beside a third-person ``camera``, whose flow pretraining
    could use on video of other robots or people). Each has its own encoder, its embedding added
    into the one latent through a gate that starts at 0 (finetuning starts from the pretrained
    model), and its own decoder. Pretraining sees ``camera`` alone."""
    policy_cameras: list[str] = field(default_factory=lambda: ["agentview", "robot0_eye_in_hand"])
    """Cameras the diffusion policy sees."""
    num_workers: int = 0
    """DataLoader worker processes."""

    def __post_init__(self) -> None:
        positive(self, "target_episodes")
        non_negative(self, "heldout_episodes", "num_workers")
        path_text(self, "target_store")

    def world_model_cameras(self) -> list[str]:
        """The cameras of the finetuned world model: ``camera``, then ``extra_cameras``."""
        cams = [self.camera, *self.extra_cameras]
        if len(set(cams)) != len(cams):
            raise LpsError(f"data.extra_cameras {self.extra_cameras} repeats a camera of the world model "
                           f"(data.camera is {self.camera!r})")
        return cams


@dataclass
class GridVariant:
    """One variant of an experiment grid (``lps experiment``): the manifest plus overrides."""

    label: str
    """Row label prefix in the results table (e.g. ``"50 demos"``)."""
    set: list[str] = field(default_factory=list)
    """``key=value`` overrides of this variant (as on the command line)."""
    methods: list[str] = field(default_factory=lambda: ["bc", "lps"])
    """Methods evaluated for this variant."""
    names: dict[str, str] = field(default_factory=dict)
    """Row names per method (e.g. ``{lps: "LPS-sim*"}``); default: the method's own label."""
    train_seeds: list[int] | None = None
    """Training seeds of this variant (default: the manifest's ``train_seeds``)."""
    compute_matched: bool = False
    """For a from-scratch world model (``finetune.from_pretrained=false``): train it for
    ``pretrain.steps + finetune.steps`` steps, as many as a pretrained one gets in both stages
    (LPS* compute-matched against LPS-sim*)."""


@dataclass
class CollectRecipe:
    """Scripted robosuite demos collected into the store (``lps collect robosuite``)."""

    task: str
    """robosuite task (one of ``lpsdata.sim.TASKS``: Lift, PickPlaceCan, NutAssemblySquare, TwoArmTransport)."""
    robot: str
    """Robot (``Panda``, ``IIWA``, ``UR5e``, ``Kinova3``)."""
    episodes: int
    """Successful episodes to store."""
    dataset: str | None = None
    """Dataset name (default ``<task>_<robot>``)."""
    cameras: list[str] = field(default_factory=lambda: ["agentview", "robot0_eye_in_hand"])
    """Cameras rendered and stored."""
    image_size: int = 84
    """Side of the stored images."""
    seed: int = 0
    """Collection base seed (episode ``i`` resets with ``episode_seed(seed, i)``; in ``[0, 1_000_000)``)."""
    horizon: int | None = None
    """Collection horizon (default: the task's ``lpsdata.sim.DEFAULT_HORIZON``)."""
    workers: int = 1
    """Simulator processes (``--workers``; the store is the same for any number)."""


@dataclass
class IngestRecipe:
    """A robomimic-layout HDF5 or robosuite demo.hdf5 file ingested into the store
    (``lps ingest robosuite``)."""

    path: str
    """The HDF5 file."""
    dataset: str | None = None
    """Dataset name (default ``<task>_<robot>`` of the file)."""
    cameras: list[str] | None = None
    """Cameras (default: the file's, or agentview + robot0_eye_in_hand for demo.hdf5)."""
    image_size: int | None = None
    """Side of the stored images (default: the file's, or 84)."""


@dataclass
class FlowRecipe:
    """Optical flow computed into the store (``lps flow compute``)."""

    camera: str
    """Camera whose flow is computed."""
    method: str = "dis-medium"
    """Flow method (``lps flow compute --help`` lists them)."""
    params: dict[str, bool | int | float | str] = field(default_factory=dict)
    """Parameters of the method, as ``lps flow compute --param KEY=VALUE`` gives them (e.g. the
    still-pixel gate of a fixed real camera: ``{still_threshold: 6, still_radius: 4}``)."""
    datasets: list[str] = field(default_factory=list)
    """Datasets (empty: every dataset of the store)."""
    workers: int = 1
    """Worker processes."""


@dataclass
class StoreRecipe:
    """How the experiment's ``store`` is built from nothing; ``lps experiment`` builds what is
    missing (each step resumes) before it trains."""

    collect: list[CollectRecipe] = field(default_factory=list)
    """Scripted demos to collect, in order."""
    ingest: list[IngestRecipe] = field(default_factory=list)
    """Files to ingest, in order."""
    flow: list[FlowRecipe] = field(default_factory=list)
    """Flow to compute, after collection and ingest."""
    stats: bool = True
    """Compute normalization statistics of every dataset whose statistics are missing or stale."""


@dataclass
class ExperimentConfig:
    """A whole experiment: data, models and every stage's settings."""

    name: str = "experiment"
    """Experiment name; runs go to ``<runs_dir>/<name>/<stage>/``."""
    store: str = "data/store.zarr"
    """Default store path (relative paths are relative to the working directory)."""
    preset: Literal["tiny", "small", "paper"] = "small"
    """Model and step-count preset applied under the manifest's own values."""
    seed: int = 0
    """Seed of everything (data order, initialization, sampling)."""
    device: str = "auto"
    """``auto`` (cuda when present), ``cpu``, ``cuda`` or ``cuda:N``."""
    runs_dir: str = "runs"
    """Root of run directories."""
    data: DataConfig = field(default_factory=DataConfig)
    world_model: WorldModelConfig = field(default_factory=WorldModelConfig)
    pretrain: PretrainConfig = field(default_factory=PretrainConfig)
    finetune: FinetuneConfig = field(default_factory=FinetuneConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    value: ValueConfig = field(default_factory=ValueConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    stage_dirs: dict[str, str] = field(default_factory=dict)
    """Explicit run directories per stage, so that grid variants share finished stages
    (e.g. ``{pretrain: runs/lift_sim/pretrain}``)."""
    grid: list[GridVariant] = field(default_factory=list)
    """Variants run by ``lps experiment`` (ignored by ``lps train`` / ``lps eval``)."""
    train_seeds: list[int] = field(default_factory=list)
    """Training seeds of every grid variant (``lps experiment``): each trains its own policy,
    finetuned world model and value under ``<stage dir>/seed<k>/``; pretraining is shared (one
    per variant, with ``seed``). Empty: one training run with ``seed``, in the stage dirs themselves."""
    store_recipe: StoreRecipe | None = None
    """How ``lps experiment`` builds ``store`` when datasets are missing (collect, ingest, flow, stats)."""

    def __post_init__(self) -> None:
        dir_name(self, "name")  # runs go to <runs_dir>/<name>/<stage>/: never outside runs_dir
        path_text(self, "store", "runs_dir")
        path_values(self, "stage_dirs")

    def run_dir(self, stage: str) -> Path:
        if stage in self.stage_dirs:
            return Path(self.stage_dirs[stage])
        return Path(self.runs_dir) / self.name / stage

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def preset_values(preset: str) -> dict[str, Any]:
    """The nested override dict a preset applies, gathered from every section's presets."""
    if preset not in PRESET_NAMES:
        raise LpsError(f"unknown preset {preset!r} (valid: {', '.join(PRESET_NAMES)})")
    out: dict[str, Any] = {}
    for presets in (WM_PRESETS, POLICY_PRESETS, VALUE_PRESETS):
        deep_update(out, presets.get(preset, {}))
    return out


# ---------------------------------------------------------------------------- loading
def load_config(manifest: str | Path | None = None, overrides: list[str] | None = None) -> ExperimentConfig:
    """Resolve a manifest (or none: defaults) plus ``key=value`` overrides into a typed config."""
    data: dict[str, Any] = {}
    where = "defaults"
    if manifest is not None:
        path = Path(manifest)
        where = str(path)
        if not path.is_file():
            raise LpsError(f"{path}: manifest not found")
        try:
            loaded = yaml.safe_load(path.read_text())
        except yaml.YAMLError as e:
            raise LpsError(f"{path}: not valid YAML ({str(e).splitlines()[0]})") from e
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise LpsError(f"{path}: a manifest must be a mapping of keys, got {type(loaded).__name__}")
        data = loaded
    cli = parse_overrides(overrides or [])
    preset = cli.get("preset", data.get("preset", ExperimentConfig.preset))
    if not isinstance(preset, str) or preset not in PRESET_NAMES:
        src = "command line" if "preset" in cli else where
        raise LpsError(f"{src}: preset: unknown preset {preset!r} (valid: {', '.join(PRESET_NAMES)})")
    base = preset_values(preset)
    # validate each layer on its own so an error names its source
    from_dict(ExperimentConfig, data, where)
    from_dict(ExperimentConfig, cli, "command line")
    merged: dict[str, Any] = {}
    for layer in (base, data, cli):
        deep_update(merged, copy.deepcopy(layer))  # never alias a layer (presets are module-level)
    return from_dict(ExperimentConfig, merged, where)


def save_config(cfg: ExperimentConfig, path: str | Path) -> None:
    """Write the resolved config as JSON (what ``config.json`` of every run holds)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp")
    tmp.write_text(json.dumps(cfg.to_dict(), indent=2))
    tmp.replace(path)


def config_from_json(path: str | Path) -> ExperimentConfig:
    """Read a run's ``config.json`` back into a typed config."""
    return from_dict(ExperimentConfig, json.loads(Path(path).read_text()), str(path))


# ---------------------------------------------------------------------------- run identity
TARGET_KEYS = ("store", "data.target", "data.target_store", "data.target_episodes", "data.heldout_episodes")
"""The target robot's training episodes."""

RUN_INDEPENDENT_KEYS = ("device", "data.num_workers", "log_every", "ckpt_every", "keep_checkpoints", "amp",
                        "finetune.pretrained_run")
"""Settings that change how a run is computed, not what it computes, and may differ between
the sessions of one run: the device and autocast (``amp``), loader workers, how often metrics
and checkpoints are written and how many are kept (a resume is exact whatever they are), and
where the pretrained run is read from. A bare name (``log_every``) matches it in every section."""


def stage_keys(stage: str, config: dict[str, Any]) -> tuple[str, ...]:
    """The settings (key prefixes) that define ``stage``'s run for a resolved config (as in
    ``config.json``): what a resumed or reused run directory must have been made with.

    Each stage has its own section and the data it reads; the finetune stage adds the pretrain
    stage's keys when it starts from it, the value stage (``value``, ``value-<mode>``) the
    finetune and policy stages' keys, so a finished stage made before an upstream setting
    changed no longer matches. Not in any stage's keys: where runs go (``name``, ``runs_dir``,
    ``stage_dirs``), the ``preset`` (its values are compared one by one), ``eval`` (results
    are cached by their own settings), ``grid`` and :data:`RUN_INDEPENDENT_KEYS`."""
    if stage == "pretrain":
        keys = ["seed", "store", "data.pretrain", "data.camera", "world_model", "pretrain"]
        if config.get("world_model", {}).get("action_dim") == 0:  # |A| is the target dataset's
            keys += ["data.target", "data.target_store"]
        if config.get("pretrain", {}).get("action_source") == "eef":
            keys.append("finetune.action_norm")
        return tuple(keys)
    if stage == "policy":
        return ("seed", *TARGET_KEYS, "data.policy_cameras", "policy")
    if stage == "finetune":
        upstream = stage_keys("pretrain", config) if config.get("finetune", {}).get("from_pretrained") else ()
        return tuple(dict.fromkeys((*upstream, "seed", *TARGET_KEYS, "data.camera", "data.extra_cameras", "world_model",
                                         "finetune")))
    if stage == "value" or stage.startswith("value-"):
        return tuple(dict.fromkeys((*stage_keys("finetune", config), *stage_keys("policy", config), "value")))
    raise LpsError(f"unknown stage {stage!r} (valid: pretrain, policy, finetune, value)")


def _flatten(node: Any, prefix: str, out: dict[str, Any]) -> dict[str, Any]:
    if isinstance(node, tuple):  # a tuple field (e.g. world_model.crop) is a list in config.json
        node = list(node)
    if isinstance(node, dict) and node:
        for k, v in node.items():
            _flatten(v, f"{prefix}.{k}" if prefix else str(k), out)
    else:
        out[prefix] = node
    return out


def _independent(key: str) -> bool:
    parts = key.split(".")
    return any(key == k or key.startswith(k + ".") or ("." not in k and k in parts[1:]) for k in RUN_INDEPENDENT_KEYS)


def config_differences(old: dict[str, Any], new: dict[str, Any], stage: str | None = None) -> list[tuple[str, Any, Any]]:
    """``(key, old value, new value)`` for each setting of ``stage``'s run (:func:`stage_keys`;
    every key when ``stage`` is None) that differs between two resolved configs (as in
    ``config.json``). A field added since the old run was made counts with its default there
    (the behaviour the old run had), so a new setting away from its default is a difference; a
    field since removed is not compared. A mapping on one side against entries on the other
    (``world_model.crop``: ``{}`` against a box) is a difference."""
    a = _flatten(_with_defaults(old, ExperimentConfig().to_dict()), "", {})
    b = _flatten(new, "", {})
    prefixes = None if stage is None else stage_keys(stage, new)
    out = []
    for key in sorted(set(a) | set(b)):
        if _independent(key):
            continue
        if prefixes is not None and not any(key == p or key.startswith(p + ".") for p in prefixes):
            continue
        if key in a and key in b:
            if a[key] != b[key]:
                out.append((key, a[key], b[key]))
        elif key in b and (anc := _leaf_above(key, a)) is not None:
            out.append((key, a[anc], b[key]))
        elif key in a and (anc := _leaf_above(key, b)) is not None:
            out.append((key, a[key], b[anc]))
    return out


def _with_defaults(config: Any, defaults: Any) -> Any:
    """``config`` with every key of ``defaults`` it lacks (recursively through mappings)."""
    if not isinstance(config, dict) or not isinstance(defaults, dict):
        return config
    out = {k: _with_defaults(v, defaults.get(k)) for k, v in config.items()}
    for k, v in defaults.items():
        out.setdefault(k, v)
    return out


def _leaf_above(key: str, flat: dict[str, Any]) -> str | None:
    """The key of ``flat`` that is a proper prefix of ``key`` (a mapping or list there), if any."""
    parts = key.split(".")
    for n in range(len(parts) - 1, 0, -1):
        if (p := ".".join(parts[:n])) in flat:
            return p
    return None
