"""The policy's speed-ups keep its numbers: per-image slicing crops take the pixels a batched
gather takes and keep the images' channels-last layout, cropping before the float conversion gives the values of converting first,
channels-last convolutions give the contiguous layout's features, gradients and training losses
to float tolerance, the stem's ReLU after its max-pool gives the values of before it, and the
UNet's GEMM convolutions and sampling Mish are nn.Conv1d's and F.mish's."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from lpsdata.stats import Normalizer
from lpstrain.config import load_config
from lpstrain.distributed import Shard
from lpstrain.policy.encoder import ImageEncoder, crop_images
from lpstrain.policy.model import DiffusionPolicy

CAMS = ["agentview", "robot0_eye_in_hand"]


def _gather_crops(x, size, top, left):
    """The crops by one advanced-indexing gather of the whole batch (the definition)."""
    n, c = x.shape[:2]
    ar = torch.arange(size)
    rows = (top[:, None] + ar)[:, None, :, None]
    cols = (left[:, None] + ar)[:, None, None, :]
    return x[torch.arange(n)[:, None, None, None], torch.arange(c)[None, :, None, None], rows, cols]


def test_slicing_crops_are_the_gathered_crops_for_the_same_draws():
    x = torch.randint(0, 256, (6, 3, 20, 24), dtype=torch.uint8)
    for shard in (None, Shard(1, 2)):
        g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
        got = crop_images(x, 16, True, g1, shard)
        m = 6 if shard is None else 12
        top = torch.randint(0, 20 - 16 + 1, (m,), generator=g2)
        left = torch.randint(0, 24 - 16 + 1, (m,), generator=g2)
        if shard is not None:
            top, left = top[shard.block(6)], left[shard.block(6)]
        assert got.dtype == torch.uint8 and got.shape == (6, 3, 16, 16)
        assert torch.equal(got, _gather_crops(x, 16, top, left))
    centre = crop_images(x, 16, False)
    assert torch.equal(centre, x[:, :, 2:18, 4:20])


def test_crops_of_channels_last_images_stay_channels_last_with_the_same_pixels():
    """Images as stored (N, H, W, 3), permuted to (N, 3, H, W), are cropped as they lie: the
    pixels of cropping the contiguous batch, already channels-last, and still so as floats."""
    stored = torch.randint(0, 256, (6, 20, 24, 3), dtype=torch.uint8)
    x = stored.permute(0, 3, 1, 2)
    for random in (True, False):
        got = crop_images(x, 16, random, torch.Generator().manual_seed(5))
        ref = crop_images(x.contiguous(), 16, random, torch.Generator().manual_seed(5))
        assert torch.equal(got, ref)
        assert got.is_contiguous(memory_format=torch.channels_last) or not random
        assert got.float().is_contiguous(memory_format=torch.channels_last)
    one_channel = crop_images(torch.zeros(2, 1, 20, 24), 16, True, torch.Generator().manual_seed(5))
    assert one_channel.shape == (2, 1, 16, 16) and one_channel.is_contiguous()


def _policy(seed=0):
    cfg = load_config(None, ["preset=tiny"]).policy
    an = Normalizer({"min": [-1.0] * 7, "max": [1.0] * 7}, "minmax")
    pn = Normalizer({"min": [-1.0] * 9, "max": [1.0] * 9}, "minmax")
    torch.manual_seed(seed)
    return DiffusionPolicy(cfg, CAMS, 7, an, 9, pn)


def test_crop_before_conversion_gives_the_values_of_converting_first():
    policy = _policy()
    enc = policy.encoder
    img = torch.randint(0, 256, (5, enc.image_size, enc.image_size, 3), dtype=torch.uint8)
    for training in (True, False):
        enc.train(training)
        got = enc.prepare_images(img, torch.Generator().manual_seed(1))
        ref = crop_images(img.permute(0, 3, 1, 2).float().div(127.5).sub(1.0), enc.crop_size, training,
                          torch.Generator().manual_seed(1))
        assert got.is_contiguous(memory_format=torch.channels_last)
        assert torch.equal(got, ref)


def test_channels_last_features_and_gradients_match_the_contiguous_layout():
    torch.manual_seed(0)
    net = ImageEncoder([16, 32, 64, 128], 32, 64)
    twin = copy.deepcopy(net)
    x = torch.randn(8, 3, 76, 76)
    out_cl = net(x.contiguous(memory_format=torch.channels_last))
    out = twin(x.contiguous())
    assert torch.allclose(out_cl, out, atol=1e-5, rtol=1e-4)
    out_cl.square().sum().backward()
    out.square().sum().backward()
    for (name, a), b in zip(net.named_parameters(), twin.parameters()):
        if a.grad is None:
            assert b.grad is None, name
            continue
        assert torch.allclose(a.grad, b.grad, atol=1e-4, rtol=1e-3), name


def test_training_losses_on_a_fixed_batch_match_the_contiguous_layout():
    """Five AdamW steps on one batch: the encoder's channels-last input against the same policy
    fed contiguous images (the layout before the speed-up)."""
    a, b = _policy(), _policy()
    rng = np.random.default_rng(0)
    s = a.encoder.image_size
    batch = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (8, 2, s, s, 3), dtype=np.uint8)) for c in CAMS}
    batch["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (8, 2, 9)).astype(np.float32))
    batch["action"] = torch.from_numpy(rng.uniform(-1, 1, (8, a.pred_horizon, 7)).astype(np.float32))
    prepare = b.encoder.prepare_images
    b.encoder.prepare_images = lambda img, g=None, sh=None: prepare(img, g, sh).contiguous()
    losses = {}
    for name, p in (("channels_last", a), ("contiguous", b)):
        opt = torch.optim.AdamW([q for q in p.parameters() if q.requires_grad], lr=1e-3)
        p.train()
        losses[name] = []
        for step in range(5):
            loss = p.compute_loss(batch, torch.Generator().manual_seed(step))
            opt.zero_grad()
            loss.backward()
            opt.step()
            losses[name].append(float(loss.detach()))
    assert losses["channels_last"][-1] < losses["channels_last"][0]
    np.testing.assert_allclose(losses["channels_last"], losses["contiguous"], rtol=1e-3)


def test_bfloat16_autocast_keeps_the_loss_curve_on_a_fixed_batch():
    """policy.amp on a CPU with native bfloat16 (lpstrain.training.autocast): forty AdamW steps
    on one batch under bfloat16 autocast follow the float32 curve, forced here whatever this
    CPU has (autocast runs bfloat16 without native kernels too, only slower)."""
    rng = np.random.default_rng(0)
    curves = {}
    for name in ("float32", "bfloat16"):
        p = _policy()
        s = p.encoder.image_size
        batch = {f"image_{c}": torch.from_numpy(rng.integers(0, 256, (8, 2, s, s, 3), dtype=np.uint8)) for c in CAMS}
        batch["proprio"] = torch.from_numpy(rng.uniform(-1, 1, (8, 2, 9)).astype(np.float32))
        batch["action"] = torch.from_numpy(rng.uniform(-1, 1, (8, p.pred_horizon, 7)).astype(np.float32))
        rng = np.random.default_rng(0)  # the same batch for both
        opt = torch.optim.AdamW([q for q in p.parameters() if q.requires_grad], lr=1e-3)
        p.train()
        curves[name] = []
        for step in range(40):
            with torch.autocast("cpu", dtype=torch.bfloat16, enabled=name == "bfloat16"):
                loss = p.compute_loss(batch, torch.Generator().manual_seed(0))  # the same noise: a curve to fit
            assert loss.dtype == torch.float32  # the loss and the weights stay float32
            opt.zero_grad()
            loss.backward()
            opt.step()
            curves[name].append(float(loss.detach()))
    f32, bf16 = np.array(curves["float32"]), np.array(curves["bfloat16"])
    assert f32[-1] < 0.5 * f32[0] and bf16[-1] < 0.5 * bf16[0]
    np.testing.assert_allclose(bf16, f32, rtol=0.02)  # the same curve, to bfloat16's precision


@pytest.mark.parametrize("gemm", [True, False], ids=["gemm", "library"])
@pytest.mark.parametrize("cin,cout,kernel,stride,padding,length", [(3, 16, 5, 1, 2, 16), (16, 16, 3, 2, 1, 16),
                                                                   (32, 32, 5, 1, 2, 4), (32, 8, 3, 2, 1, 5)])
def test_temporal_conv_is_conv1d_with_its_parameters(cin, cout, kernel, stride, padding, length, gemm, monkeypatch):
    """The UNet's convolution gives nn.Conv1d's outputs and gradients and loads its state dict,
    as one GEMM (the CPUs of GEMM_CAPABILITIES) and as the library's kernel (the others)."""
    from lpstrain.policy import unet
    from lpstrain.policy.unet import TemporalConv

    here = torch.backends.cpu.get_cpu_capability()
    monkeypatch.setattr(unet, "GEMM_CAPABILITIES", (here,) if gemm else ())
    assert unet.gemm_convolutions(torch.zeros(1, cin, length)) is gemm
    torch.manual_seed(0)
    ref = torch.nn.Conv1d(cin, cout, kernel, stride=stride, padding=padding)
    conv = TemporalConv(cin, cout, kernel, stride, padding)
    conv.load_state_dict(ref.state_dict())
    x = torch.randn(4, cin, length, requires_grad=True)
    y, y_ref = conv(x), ref(x)
    assert y.shape == y_ref.shape
    torch.testing.assert_close(y, y_ref, rtol=1e-5, atol=1e-5)
    g = torch.randn_like(y_ref)
    grads = torch.autograd.grad(y, (x, conv.weight, conv.bias), g)
    grads_ref = torch.autograd.grad(y_ref, (x, ref.weight, ref.bias), g)
    for a, b in zip(grads, grads_ref):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-5)


def test_unet_mish_without_gradients_is_torchs_mish():
    """The one-exp form used while sampling equals F.mish, also where e^x overflows; with
    gradients (training) it is F.mish itself."""
    from lpstrain.policy.unet import mish

    x = torch.cat([torch.linspace(-30, 30, 2001), torch.tensor([-100.0, 100.0, 1e4])])
    with torch.no_grad():
        torch.testing.assert_close(mish(x), torch.nn.functional.mish(x), rtol=1e-5, atol=1e-6)
        assert torch.isnan(mish(torch.tensor([float("nan")]))).all()
    xg = x.clone().requires_grad_(True)
    (g,) = torch.autograd.grad(mish(xg).sum(), xg)
    (g_ref,) = torch.autograd.grad(torch.nn.functional.mish(xg).sum(), xg)
    torch.testing.assert_close(g, g_ref)


def test_stem_relu_after_the_max_pool_is_relu_before_it():
    """The stem as conv -> GroupNorm -> max-pool -> ReLU gives the features and gradients of
    conv -> GroupNorm -> ReLU -> max-pool (the ResNet order), with the same parameters."""
    torch.manual_seed(0)
    enc = ImageEncoder([8, 16], num_keypoints=4, feature_dim=6)
    with torch.no_grad():
        enc.stem[1].weight.uniform_(-1.5, 1.5)  # negative GroupNorm scales too
    conv, norm = enc.stem[0], enc.stem[1]
    resnet_order = torch.nn.Sequential(conv, norm, torch.nn.ReLU(), torch.nn.MaxPool2d(3, 2, 1))
    x = torch.randn(3, 3, 30, 30)
    got, ref = enc.stem(x), resnet_order(x)
    torch.testing.assert_close(got, ref)
    g = torch.randn_like(ref)
    ga = torch.autograd.grad(got, (conv.weight, norm.weight, norm.bias), g)
    gb = torch.autograd.grad(resnet_order(x), (conv.weight, norm.weight, norm.bias), g)
    for a, b in zip(ga, gb):
        torch.testing.assert_close(a, b)
    assert list(enc.state_dict())[:3] == ["stem.0.weight", "stem.1.weight", "stem.1.bias"]  # checkpoints load


def test_the_unet_convolutions_are_one_gemm_only_on_the_cpus_measured_faster():
    """GEMM convolutions where the measurement said so (AVX2 CPUs), the library's elsewhere: on
    another device (``meta`` stands in for CUDA) and on a CPU of another capability."""
    from lpstrain.policy import unet

    assert unet.GEMM_CAPABILITIES == ("AVX2",)
    cpu = torch.zeros(2, 4, 8)
    assert unet.gemm_convolutions(cpu) is (torch.backends.cpu.get_cpu_capability() == "AVX2")
    assert not unet.gemm_convolutions(torch.zeros(2, 4, 8, device="meta"))
