"""World model: API shapes, losses, pretrain -> finetune weight transfer, exact resume, and the
open-loop prediction report (tiny preset, 24-32 px fixture store)."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from safetensors.torch import load_file

from lpsdata.errors import LpsError
from lpstrain.config import load_config
from lpstrain.world_model.config import PRESETS, WorldModelConfig
from lpstrain.training import load_checkpoint
from lpstrain.world_model.model import WorldModel
from lpstrain.world_model.train import run_finetune, run_pretrain
from tests.lpstrain.wm_fixtures import make_wm_store, write_manifest


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return make_wm_store(tmp_path_factory.mktemp("wm_store"))


@pytest.fixture(autouse=True)
def keep_presets():
    # load_config merges overrides into the preset dicts themselves; keep tests independent
    import copy

    from lpstrain.world_model import config as wm_config

    saved = copy.deepcopy(wm_config.PRESETS)
    yield
    wm_config.PRESETS.clear()
    wm_config.PRESETS.update(saved)


pytestmark = pytest.mark.usefixtures("one_thread")


def tiny_model(action_dim: int = 7, use_flow: bool = False) -> WorldModel:
    torch.manual_seed(0)
    return WorldModel(WorldModelConfig(**PRESETS["tiny"]["world_model"]), action_dim, use_flow=use_flow)


def fake_batch(B=2, T=8, H=24, A=7, flow=False):
    g = torch.Generator().manual_seed(1)
    base = torch.randint(0, 255, (B, 1, H // 4, H // 4, 3), generator=g)
    img = base.repeat_interleave(4, 2).repeat_interleave(4, 3).expand(B, T, H, H, 3).to(torch.uint8)
    b = {
        "image_agentview": img.contiguous(),
        "reward": (torch.rand(B, T, generator=g) < 0.2).float(),
        "is_first": torch.zeros(B, T, dtype=torch.bool),
        "is_terminal": torch.zeros(B, T, dtype=torch.bool),
    }
    if flow:
        b["flow"] = torch.randn(B, T, H, H, 2, generator=g)
    else:
        b["action"] = torch.rand(B, T, A, generator=g) * 2 - 1
    return b


def test_api_shapes_and_filtering_matches_observe():
    wm = tiny_model()
    B, T, A = 3, 6, 7
    imgs = torch.randint(0, 255, (B, T, 40, 40, 3), dtype=torch.uint8)  # any size: resized inside
    acts = torch.rand(B, T, A) * 2 - 1
    first = torch.zeros(B, T, dtype=torch.bool)
    first[:, 0] = True
    first[1, 3] = True  # an episode boundary inside the sequence
    with torch.no_grad():
        post = wm.observe({"agentview": imgs}, acts, first, sample=False)
        S, K, D = wm.cfg.stoch, wm.cfg.classes, wm.cfg.deter
        assert post["deter"].shape == (B, T, D) and post["stoch"].shape == (B, T, S, K)
        feat = wm.feature(post)
        assert feat.shape == (B, T, wm.feature_dim) == (B, T, D + S * K)
        assert wm.decode(feat).shape == (B, T, 32, 32, 3)
        assert wm.reward(feat).shape == (B, T) and wm.cont(feat).shape == (B, T)
        # closed-loop filtering one frame at a time gives the same states
        state = wm.initial(B)
        for t in range(T):
            prev = acts[:, t - 1] if t > 0 else torch.zeros(B, A)
            state = wm.obs_step(state, prev, {"agentview": imgs[:, t]}, first[:, t], sample=False)
            torch.testing.assert_close(state["deter"], post["deter"][:, t])
            torch.testing.assert_close(state["stoch"], post["stoch"][:, t])
        # batched imagination: the states after each action; plan i depends only on plan i
        start = {k: v[:, -1] for k, v in post.items()}
        plans = torch.rand(B, 16, A) * 2 - 1
        imag = wm.imagine(start, plans, sample=False)
        assert imag["deter"].shape == (B, 16, D) and imag["stoch"].shape == (B, 16, S, K)
        one = wm.imagine({k: v[1:2] for k, v in start.items()}, plans[1:2], sample=False)
        torch.testing.assert_close(one["deter"][0], imag["deter"][1])
        assert (imag["stoch"].sum(-1) - 1).abs().max() < 1e-5  # one-hot latents


@pytest.mark.parametrize("use_flow", [True, False])
def test_losses_finite_and_decrease_on_a_fixed_batch(use_flow):
    wm = tiny_model(use_flow=use_flow)
    batch = fake_batch(flow=use_flow)
    opt = torch.optim.Adam(wm.parameters(), lr=3e-3)
    losses = []
    for _ in range(25):
        loss, m = wm(batch)
        assert all(torch.isfinite(v) for v in m.values())
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(m["loss"]))
    assert sum(losses[-3:]) / 3 < 0.7 * losses[0]
    if use_flow:  # the flow encoder is trained end to end
        assert wm.flow_encoder.out.weight.grad is not None and wm.flow_encoder.out.weight.grad.abs().sum() > 0


def test_bfloat16_autocast_keeps_the_loss_curve_on_a_fixed_batch():
    """pretrain.amp / finetune.amp on a CPU with native bfloat16 (lpstrain.training.autocast):
    25 Adam steps on one batch under bfloat16 autocast follow the float32 curve, forced here
    whatever this CPU has (autocast runs bfloat16 without native kernels too, only slower)."""
    curves = {}
    for name in ("float32", "bfloat16"):
        wm = tiny_model(use_flow=True)
        batch = fake_batch(flow=True)
        opt = torch.optim.Adam(wm.parameters(), lr=1e-3)
        curve = []
        for step in range(25):
            torch.manual_seed(step)  # the same latent samples on both sides
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "bfloat16"):
                loss, m = wm(batch)
            opt.zero_grad()
            loss.backward()
            opt.step()
            curve.append(float(m["loss"]))
        curves[name] = curve
    f32, bf16 = torch.tensor(curves["float32"]), torch.tensor(curves["bfloat16"])
    assert f32[-1] < 0.7 * f32[0] and bf16[-1] < 0.7 * bf16[0]
    torch.testing.assert_close(bf16, f32, rtol=0.02, atol=0.0)  # the same curve, to bfloat16's precision


def test_pretrain_finetune_transfer(store, tmp_path):
    manifest = write_manifest(tmp_path, store, "xfer")
    cfg = load_config(manifest, ["pretrain.keep_checkpoints=1"])
    pre = run_pretrain(cfg)
    assert sorted(p.name for p in (pre / "checkpoints").iterdir()) == [f"{cfg.pretrain.steps:08d}", "last"]
    rows = [json.loads(line) for line in (pre / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == cfg.pretrain.steps and all(torch.isfinite(torch.tensor(r["train/loss"])) for r in rows)
    assert (pre / "done").is_file() and (pre / "checkpoints" / "last").is_symlink()
    pre_w = load_file(str(pre / "checkpoints" / "last" / "model.safetensors"))
    assert any(k.startswith("flow_encoder.") for k in pre_w)

    # finetune for 1 step: every weight is the pretrained one moved by one Adam step (at most lr)
    ft_cfg = load_config(manifest, ["finetune.steps=1"])
    ft = run_finetune(ft_cfg)
    ft_w = load_file(str(ft / "checkpoints" / "last" / "model.safetensors"))
    assert not any(k.startswith("flow_encoder.") for k in ft_w)
    assert set(ft_w) == {k for k in pre_w if not k.startswith("flow_encoder.")}
    for k in ft_w:
        torch.testing.assert_close(ft_w[k], pre_w[k], rtol=0, atol=ft_cfg.finetune.lr * 1.001)
    loaded = load_checkpoint(ft, "world_model")
    wm = loaded.model
    assert wm.flow_encoder is None and wm.action_dim == 7
    assert loaded.meta["action_source"] == "robot" and loaded.normalizer is not None
    assert wm.camera == "agentview" and loaded.meta["pretrained"].startswith(str(pre))

    # a real finetune run trains from the pretrained weights on robot actions
    ft2 = run_finetune(load_config(manifest, ["finetune.steps=3", "name=xfer2", f"finetune.pretrained_run={pre}"]))
    rows = [json.loads(line) for line in (ft2 / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1, 2, 3] and all(r["train/loss"] == r["train/loss"] for r in rows)
    w2 = load_file(str(ft2 / "checkpoints" / "last" / "model.safetensors"))
    assert not torch.equal(w2["rssm.gru.linear.weight"], pre_w["rssm.gru.linear.weight"])

    # the open-loop report on the held-out episode
    from lpstrain.world_model.predict import predict_from_run

    rep = predict_from_run(ft2, tmp_path / "pred")
    assert len(rep["mse_per_step"]) == 16 and len(rep["cosine_per_step"]) == 16 and rep["episodes"] == [4]
    assert rep["windows"] == [[4, 0]]  # 24 frames hold one window of 5 + 16
    assert (tmp_path / "pred" / "open_loop.png").stat().st_size > 0
    assert json.loads((tmp_path / "pred" / "open_loop.json").read_text())["horizon"] == 16


def test_eef_pretraining_uses_robot_actions(store, tmp_path):
    manifest = write_manifest(tmp_path, store, "eef")
    run = run_pretrain(load_config(manifest, ["pretrain.action_source=eef", "pretrain.steps=2"]))
    w = load_file(str(run / "checkpoints" / "last" / "model.safetensors"))
    assert not any(k.startswith("flow_encoder.") for k in w)
    meta = json.loads((run / "checkpoints" / "last" / "meta.json").read_text())
    stats = json.loads((run / "checkpoints" / "last" / "stats.json").read_text())
    assert meta["action_source"] == "eef" and set(stats["pretrain_action_normalizers"]) == {"lift_iiwa", "lift_ur5e"}


def test_video_only_pretraining_has_no_action(store, tmp_path):
    """pretrain.action_source=none (the flow-vs-none control): a dataset of video alone (no
    actions, no flow) pretrains with a zero action; finetuning and the open-loop report take it."""
    from lpsdata.stats import compute_stats
    from lpsdata.store import Store
    from lpstrain.world_model.predict import predict_from_run
    from tests.factories import make_spec, make_store

    video = make_store(tmp_path / "video.zarr", {"play": (make_spec("play", image_size=32, action_dim=None), [20, 20])})
    with Store.open(video, "a") as s:
        compute_stats(s["play"])
        assert not s["play"].has("flow_agentview") and s["play"].spec.action_space is None
    manifest = write_manifest(tmp_path, store, "none")
    cfg = load_config(manifest, ["pretrain.action_source=none", "pretrain.steps=3",
                                 f"data.pretrain=[{{dataset: play, store: {video}}}]"])
    pre = run_pretrain(cfg)
    loaded = load_checkpoint(pre, "world_model")
    assert loaded.meta["action_source"] == "none" and loaded.model.flow_encoder is None
    rows = [json.loads(line) for line in (pre / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 3 and all(r["train/loss"] == r["train/loss"] for r in rows)
    rep = predict_from_run(pre, tmp_path / "pred", cfg=cfg)
    assert len(rep["mse_per_step"]) == 16
    ft = run_finetune(load_config(manifest, ["finetune.steps=1", f"finetune.pretrained_run={pre}", "name=none_ft"]))
    assert load_checkpoint(ft, "world_model").normalizer is not None


def test_resume_matches_uninterrupted_run(store, tmp_path):
    manifest = write_manifest(tmp_path, store, "resume")
    common = ["finetune.from_pretrained=false", "finetune.log_every=1", "finetune.ckpt_every=3"]
    full = run_finetune(load_config(manifest, common + ["finetune.steps=5", "name=full"]))
    # the interrupted run: killed after its step-3 checkpoint (copied from the full one), then started again
    part = full.parents[1] / "part" / "finetune"
    shutil.copytree(full, part, symlinks=True)
    shutil.rmtree(part / "checkpoints" / "00000005")
    (part / "checkpoints" / "last").unlink()
    (part / "checkpoints" / "last").symlink_to("00000003")
    (part / "done").unlink()
    (part / "metrics.jsonl").write_text("".join(x + "\n" for x in (full / "metrics.jsonl").read_text().splitlines()[:3]))
    assert run_finetune(load_config(manifest, common + ["finetune.steps=5", "name=part"])) == part
    a = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    b = [json.loads(x) for x in (part / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in b] == [1, 2, 3, 4, 5]
    for ra, rb in zip(a, b):
        assert ra["train/loss"] == pytest.approx(rb["train/loss"], rel=1e-6), ra["step"]
    wa = load_file(str(full / "checkpoints" / "last" / "model.safetensors"))
    wb = load_file(str(part / "checkpoints" / "last" / "model.safetensors"))
    for k in wa:
        torch.testing.assert_close(wa[k], wb[k], rtol=1e-5, atol=1e-6)


def test_clear_errors(store, tmp_path):
    manifest = write_manifest(tmp_path, store, "err")
    # the target dataset has no flow: pretraining on it with flow names the fix
    cfg = load_config(manifest)
    cfg.data.pretrain[0].dataset = "lift_panda"
    with pytest.raises(LpsError, match="lps flow compute"):
        run_pretrain(cfg)
    cfg = load_config(manifest, ["name=nopre"])
    with pytest.raises(LpsError, match="stage=pretrain"):
        run_finetune(cfg)
    with pytest.raises(LpsError, match="action_source"):
        load_config(manifest, ["pretrain.action_source=joints"])
    with pytest.raises(LpsError, match="world_model.image_size"):
        run_pretrain(load_config(manifest, ["world_model.image_size=48", "name=badsize"]))


def test_twohot_and_symlog_round_trip():
    from lpstrain.nets import TwoHot, symexp, symlog

    x = torch.tensor([-300.0, -1.5, 0.0, 0.3, 7.0, 1000.0])
    torch.testing.assert_close(symexp(symlog(x)), x, rtol=1e-5, atol=1e-5)
    th = TwoHot(255)
    t = th.target(x)
    assert torch.allclose(t.sum(-1), torch.ones(6)) and ((t > 0).sum(-1) <= 2).all()
    # logits that put the two-hot weights on the bins decode back to the value
    torch.testing.assert_close(th.mean(t.clamp_min(1e-12).log()), x, rtol=1e-3, atol=1e-3)


def test_an_extra_camera_starts_as_the_one_camera_model_and_learns():
    """A second camera's encoder enters through a gate at 0: with the first camera's modules of a
    one-camera model, the two-camera model's states are that model's until training moves the
    gate, and its decoder's loss is part of the training loss."""
    cfg = WorldModelConfig(**PRESETS["tiny"]["world_model"])
    torch.manual_seed(0)
    one = WorldModel(cfg, 7, ["agentview"])
    two = WorldModel(cfg, 7, ["agentview", "robot0_eye_in_hand"])
    mods = two.named_modules_for_checkpoint()
    for name, m in one.named_modules_for_checkpoint().items():
        mods[name].load_state_dict(m.state_dict())
    assert "extra_cameras" in mods and torch.equal(two.extra_cameras.gates, torch.zeros(1))
    b = fake_batch()
    wrist = torch.flip(b["image_agentview"], dims=[-2])  # another view of the scene
    first = torch.zeros(2, 8, dtype=torch.bool)
    first[:, 0] = True
    with torch.no_grad():
        p1 = one.observe({"agentview": b["image_agentview"]}, b["action"], first, sample=False)
        p2 = two.observe({"agentview": b["image_agentview"], "robot0_eye_in_hand": wrist}, b["action"], first, sample=False)
    torch.testing.assert_close(p2["deter"], p1["deter"])
    with pytest.raises(LpsError, match="robot0_eye_in_hand"):
        two.observe({"agentview": b["image_agentview"]}, b["action"], first)

    loss, metrics = two({**b, "image_robot0_eye_in_hand": wrist})
    torch.testing.assert_close(metrics["image"], metrics["image_agentview"] + metrics["image_robot0_eye_in_hand"])
    loss.backward()
    assert two.extra_cameras.gates.grad.abs().item() > 0  # the gate learns to let the view in
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in two.extra_cameras.decoders.parameters())
    frames = two.decode(two.feature(p2), "robot0_eye_in_hand")
    assert frames.shape == (2, 8, 32, 32, 3)
    with pytest.raises(LpsError, match="not 'sideview'"):
        two.decode(two.feature(p2), "sideview")
    with pytest.raises(LpsError, match="distinct cameras"):
        WorldModel(cfg, 7, ["agentview", "agentview"])


def test_finetuning_adds_the_extra_cameras_to_a_pretrained_model(store, tmp_path):
    """data.extra_cameras: pretraining sees data.camera alone; finetuning loads it, adds the
    wrist camera's encoder, gate and decoder, and records both cameras; a camera the target
    dataset lacks, or one named twice, is an error naming the setting."""
    from lpsdata.stats import compute_stats
    from lpsdata.store import Store
    from tests.factories import make_spec, make_store

    target = make_store(tmp_path / "target.zarr", {
        "panda2": (make_spec("panda2", cameras=("agentview", "robot0_eye_in_hand"), image_size=32), [24, 24, 24])})
    with Store.open(target, "a") as s:
        compute_stats(s["panda2"])
    manifest = write_manifest(tmp_path, store, "xcam")
    pre = run_pretrain(load_config(manifest))
    common = ["data.target=panda2", f"data.target_store={target}", f"finetune.pretrained_run={pre}"]
    ft = run_finetune(load_config(manifest, common + ["name=xcam_ft", "data.extra_cameras=[robot0_eye_in_hand]", "finetune.steps=3"]))
    pre_w = load_file(str(pre / "checkpoints" / "last" / "model.safetensors"))
    assert not any(k.startswith("extra_cameras.") for k in pre_w)
    loaded = load_checkpoint(ft, "world_model")
    assert loaded.model.cameras == ("agentview", "robot0_eye_in_hand")
    assert loaded.meta["cameras"] == ["agentview", "robot0_eye_in_hand"] and loaded.meta["camera"] == "agentview"
    gate = float(loaded.model.extra_cameras.gates.detach().abs())
    assert gate > 0  # trained in
    # finetune.gate_lr: the gate in an Adam group of its own moves by about that rate per step
    fast = run_finetune(load_config(manifest, common + ["name=xcam_fast", "data.extra_cameras=[robot0_eye_in_hand]",
                                                        "finetune.steps=3", "finetune.gate_lr=0.05"]))
    fast_gate = float(load_checkpoint(fast, "world_model").model.extra_cameras.gates.detach().abs())
    assert fast_gate > 20 * gate and fast_gate <= 3 * 0.05 * 1.01
    with pytest.raises(LpsError, match="finetune.gate_lr"):
        load_config(manifest, ["finetune.gate_lr=0"])
    rows = [json.loads(line) for line in (ft / "metrics.jsonl").read_text().splitlines()]
    assert all("train/image_robot0_eye_in_hand" in r for r in rows)
    # open-loop prediction of the two-camera model on the episodes it did not train on: the
    # held-out one, and those past data.target_episodes
    from lpstrain.world_model.predict import predict_from_run

    assert predict_from_run(ft, tmp_path / "pred", horizon=8)["episodes"] == [2]
    fewer = load_config(manifest, common + ["data.extra_cameras=[robot0_eye_in_hand]", "data.target_episodes=1"])
    assert predict_from_run(ft, tmp_path / "pred1", horizon=8, cfg=fewer)["episodes"] == [1, 2]

    with pytest.raises(LpsError, match=r"no camera 'sideview'.*data\.extra_cameras\[0\]"):
        run_finetune(load_config(manifest, common + ["name=xcam_bad", "data.extra_cameras=[sideview]"]))
    with pytest.raises(LpsError, match="repeats a camera"):
        run_finetune(load_config(manifest, common + ["name=xcam_bad2", "data.extra_cameras=[agentview]"]))
    assert not (tmp_path / "runs" / "xcam_bad").exists() and not (tmp_path / "runs" / "xcam_bad2").exists()


def test_a_crop_is_all_the_model_sees_of_its_camera():
    """world_model.crop: the model embeds, reconstructs and (for the pretrained camera) reads the
    flow of the box alone, at the stored resolution; pixels outside it change nothing; the
    other cameras are seen whole."""
    from lpstrain.world_model.model import crop, to_float_images

    box = (0.25, 0.5, 0.5, 0.5)  # rows 12-36, columns 24-48 of a 48 px image
    cfg = WorldModelConfig(**{**PRESETS["tiny"]["world_model"], "crop": {"agentview": box}})
    torch.manual_seed(0)
    wm = WorldModel(cfg, 7, ["agentview", "robot0_eye_in_hand"], use_flow=True)
    g = torch.Generator().manual_seed(0)
    img = torch.randint(0, 255, (3, 48, 48, 3), generator=g, dtype=torch.uint8)
    assert crop(img, box).shape == (3, 24, 24, 3) and torch.equal(crop(img, box), img[:, 12:36, 24:48])
    assert crop(img, None) is img
    # the box is resized from its own 24 stored pixels, not from a resized whole image
    torch.testing.assert_close(wm.view(img, "agentview"), to_float_images(img[:, 12:36, 24:48], 32))
    torch.testing.assert_close(wm.view(img, "robot0_eye_in_hand"), to_float_images(img, 32))

    outside = img.clone()
    outside[:, :12] = 0
    outside[:, :, :24] = 255
    wrist = torch.randint(0, 255, (3, 48, 48, 3), generator=g, dtype=torch.uint8)
    with torch.no_grad():
        e1 = wm.embed({"agentview": img, "robot0_eye_in_hand": wrist})
        e2 = wm.embed({"agentview": outside, "robot0_eye_in_hand": wrist})
        torch.testing.assert_close(e1, e2)
        flow = torch.randn(3, 48, 48, 2, generator=g)
        other = flow.clone()
        other[:, 40:] = 9.0
        torch.testing.assert_close(wm.flow_action(flow), wm.flow_action(other))
        assert not torch.allclose(wm.flow_action(flow), wm.flow_action(flow.flip(1)))

    # training: the image loss is against the box (every pixel outside it can change freely)
    b = fake_batch(H=48, flow=True)
    b["image_robot0_eye_in_hand"] = b["image_agentview"].flip(-2).contiguous()
    torch.manual_seed(3)
    loss1, m1 = wm(b)
    b2 = dict(b, image_agentview=b["image_agentview"].clone())
    b2["image_agentview"][:, :, 40:] = 0
    torch.manual_seed(3)
    loss2, m2 = wm(b2)
    torch.testing.assert_close(m1["image_agentview"], m2["image_agentview"])

    with pytest.raises(LpsError, match=r"crop\.agentview.*inside the image"):
        from_dict_crop = {"world_model": {"crop": {"agentview": [0.5, 0.0, 0.6, 0.5]}}}
        from lpstrain.typed_config import from_dict
        from lpstrain.config import ExperimentConfig

        from_dict(ExperimentConfig, from_dict_crop, "manifest.yaml")
    with pytest.raises(LpsError, match=r"crop\.agentview.*expected 4 values"):
        from_dict(ExperimentConfig, {"world_model": {"crop": {"agentview": [0.5, 0.0]}}}, "manifest.yaml")


def test_finetuning_keeps_the_pretrained_crop(store, tmp_path):
    """A crop pretrains and finetunes end to end (the store's 24-32 px images, its flow), is
    recorded in the checkpoint, and finetuning with another crop than the pretrained one's is
    an error before anything is written."""
    manifest = write_manifest(tmp_path, store, "crop")
    crop_set = ["world_model.crop.agentview=[0.0,0.25,0.75,0.5]"]
    pre = run_pretrain(load_config(manifest, crop_set + ["pretrain.steps=2"]))
    ft = run_finetune(load_config(manifest, crop_set + ["finetune.steps=2"]))
    loaded = load_checkpoint(ft, "world_model")
    assert loaded.model.cfg.crop == {"agentview": (0.0, 0.25, 0.75, 0.5)}
    assert loaded.meta["world_model"]["crop"] == {"agentview": [0.0, 0.25, 0.75, 0.5]}
    assert load_checkpoint(pre, "world_model").model.cfg.crop == loaded.model.cfg.crop
    from lpstrain.world_model.predict import predict_from_run

    rep = predict_from_run(ft, tmp_path / "pred", horizon=8)
    assert len(rep["mse_per_step"]) == 8 and all(v == v for v in rep["mse_per_step"])
    with pytest.raises(LpsError, match="world_model.crop"):
        run_finetune(load_config(manifest, ["name=crop_other", f"finetune.pretrained_run={pre}", "finetune.steps=2"]))
    assert not (tmp_path / "runs" / "crop_other").exists()
