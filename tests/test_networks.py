"""DepthNet, PoseNet+MaskNet, discriminator and the inference preparation (mgdepth.networks)."""

import copy

import pytest
import torch
from torch import nn

from mgdepth.config import Config, apply_overrides, preset
from mgdepth.errors import MgdepthError
from mgdepth.networks import Networks, build_networks, count_parameters
from mgdepth.networks.depth import DispResNet
from mgdepth.networks.discriminator import Discriminator
from mgdepth.networks.fuse import finest_only, fold_batchnorm, prepare_for_inference
from mgdepth.networks.pose_mask import PoseMaskNet
from mgdepth.networks.pose_resnet import PoseResNet

SIZES = [(128, 416), (192, 640)]  # (H, W) of the paper's two resolutions


@pytest.fixture(scope="module")
def depth18() -> DispResNet:
    torch.manual_seed(0)
    return DispResNet("resnet18").eval()


def randomise_batchnorm(net: nn.Module, seed: int = 0) -> None:
    """Give every BN non-trivial statistics and affine parameters, as after training."""
    gen = torch.Generator().manual_seed(seed)
    for m in net.modules():
        if isinstance(m, nn.BatchNorm2d):
            c = m.num_features
            m.running_mean.copy_(torch.randn(c, generator=gen) * 0.1)
            m.running_var.copy_(torch.rand(c, generator=gen) * 0.5 + 0.5)
            m.weight.data.copy_(torch.rand(c, generator=gen) * 0.5 + 0.5)
            m.bias.data.copy_(torch.randn(c, generator=gen) * 0.1)


# ---------------------------------------------------------------- DepthNet


@pytest.mark.parametrize("hw", SIZES)
@pytest.mark.parametrize("batch", [1, 4])
def test_depth_shapes_dtype_and_range(depth18, hw, batch):
    h, w = hw
    with torch.no_grad():
        disps = depth18(torch.rand(batch, 3, h, w))
    assert isinstance(disps, list) and len(disps) == 4
    for s, d in enumerate(disps):
        assert d.shape == (batch, 1, h >> s, w >> s)
        assert d.dtype == torch.float32
        # 10 * sigmoid + 0.01: strictly inside (0.01, 10.01), so depth = 1/disp is finite and positive
        assert bool((d > 0.01).all()) and bool((d < 10.01).all())


def test_resnet50_depth_forward_at_416x128():
    torch.manual_seed(0)
    net = DispResNet("resnet50").eval()
    assert net.encoder.num_ch_enc == (64, 256, 512, 1024, 2048)
    with torch.no_grad():
        disps = net(torch.rand(1, 3, 128, 416))
    assert [tuple(d.shape) for d in disps] == [(1, 1, 128 >> s, 416 >> s) for s in range(4)]
    assert all(bool(torch.isfinite(d).all()) for d in disps)


def test_resnet50_depthnet_is_geonets_decoder_and_coarser_disparities_feed_finer_ones():
    """GeoNet's disp_net_res50: BN + ReLU 3x3 convs, widths 512..16, each disparity fed (upsampled x2)
    into the next finer level. Perturbing the coarsest head changes the finest output only there."""
    torch.manual_seed(0)
    geo = DispResNet("resnet50").eval()
    assert geo.decoder == "geonet" and geo.decoder_channels == (16, 32, 64, 128, 256, 512)
    assert [seq[0].out_channels for seq in geo.geonet.upconv] == [16, 32, 64, 128, 256]
    # iconv inputs: upconv + skip (+ the coarser disparity at 1/1, 1/2, 1/4): torchvision skips 64..1024
    widths = [16 + 1, 32 + 64 + 1, 64 + 256 + 1, 128 + 512, 256 + 1024]
    assert [seq[0].in_channels for seq in geo.geonet.iconv] == widths
    assert any(isinstance(m, nn.BatchNorm2d) for m in geo.geonet.modules())
    # The behaviour on the (cheaper) ResNet-18 trunk: the decoder is the same code.
    geo18 = DispResNet("resnet18", decoder="geonet").eval()
    sc = DispResNet("resnet18").eval()
    assert geo18.decoder == "geonet" and sc.decoder == "sc-sfmlearner" and not hasattr(sc, "geonet")
    x = torch.rand(1, 3, 64, 96)
    for net, feeds in ((geo18, True), (sc, False)):
        with torch.no_grad():
            before = net(x)
            net.disp_heads[3].bias.add_(1.0)  # the 1/8 disparity only
            after = net(x)
        assert not torch.allclose(before[3], after[3])
        assert torch.allclose(before[0], after[0]) is not feeds, net.decoder
    one = DispResNet("resnet18", num_scales=1, decoder="geonet").eval()
    assert len(one.disp_heads) == 4  # still all four: the finest is computed from the coarser ones
    with torch.no_grad():
        assert [tuple(d.shape) for d in one(x)] == [(1, 1, 64, 96)]
    with pytest.raises(MgdepthError, match="unknown depth decoder"):
        DispResNet("resnet18", decoder="vgg")


def test_checkpoints_without_a_depth_decoder_key_load_as_sc_sfmlearner():
    import json

    from mgdepth.checkpoint import config_from_metadata

    old = {k: v for k, v in preset("bmp").to_dict().items() if k != "depth_decoder"}
    assert config_from_metadata({"config": json.dumps(old)}, "old").depth_decoder == "sc-sfmlearner"
    assert preset("bmp").depth_decoder == "auto"
    assert build_networks(preset("bmp")).depth.decoder == "geonet"


def test_depth_same_outputs_in_train_and_eval_mode_and_num_scales():
    torch.manual_seed(0)
    net = DispResNet("resnet18", num_scales=2)
    x = torch.rand(2, 3, 64, 96)
    train_out = net.train()(x)
    with torch.no_grad():
        eval_out = net.eval()(x)
    assert [d.shape for d in train_out] == [d.shape for d in eval_out] == [(2, 1, 64, 96), (2, 1, 32, 48)]
    assert len(net.disp_heads) == 2


def test_depth_encoder_choice_changes_the_network():
    r18, r50 = DispResNet("resnet18"), DispResNet("resnet50")
    assert 11e6 < count_parameters(r18.encoder) < 11.5e6  # ResNet-18 trunk without the fc layer
    assert 23e6 < count_parameters(r50.encoder) < 24e6  # ResNet-50 trunk without the fc layer
    with pytest.raises(MgdepthError, match="resnet18"):
        DispResNet("vgg16")
    with pytest.raises(MgdepthError, match="num_scales"):
        DispResNet("resnet18", num_scales=5)


def test_max_and_initial_disparity_options():
    torch.manual_seed(0)
    x = torch.rand(2, 3, 64, 96)
    with torch.no_grad():
        wide = DispResNet("resnet18", max_disparity=100.0, init_disparity=1.0).eval()(x)
        default = DispResNet("resnet18").eval()(x)
    for d in wide:  # starts near the requested disparity at every scale, within (0.01, 100)
        assert bool((d > 0.01).all()) and bool((d < 100).all())
        assert abs(float(d.mean()) - 1.0) < 0.1
    assert abs(float(default[0].mean()) - 5.01) < 1.0  # sigmoid midpoint of 10 * sigmoid + 0.01
    with pytest.raises(MgdepthError, match="init_disparity"):
        DispResNet("resnet18", init_disparity=20.0)


@pytest.mark.parametrize("bad_hw, msg", [((130, 416), "height 130 is not a multiple of 32; use 128 or 160"),
                                         ((128, 410), "width 410 is not a multiple of 32; use 384 or 416"),
                                         ((16, 64), "height 16 is not a multiple of 32; use 32")])
def test_sizes_not_multiple_of_32_raise_for_every_network(depth18, bad_hw, msg):
    h, w = bad_hw
    x = torch.rand(1, 3, h, w)
    with pytest.raises(MgdepthError, match=msg):
        depth18(x)
    with pytest.raises(MgdepthError, match=msg):
        PoseMaskNet(2)(x, torch.rand(1, 2, 3, h, w))
    with pytest.raises(MgdepthError, match=msg):
        Discriminator(8)(x)


def test_wrong_channels_or_source_count_raise(depth18):
    with pytest.raises(MgdepthError, match=r"\(B, 3, H, W\)"):
        depth18(torch.rand(1, 1, 64, 64))
    with pytest.raises(MgdepthError, match="sequence_length"):
        PoseMaskNet(2)(torch.rand(1, 3, 64, 64), torch.rand(1, 4, 3, 64, 64))


# ---------------------------------------------------------------- PoseNet + MaskNet


@pytest.mark.parametrize("hw", SIZES)
@pytest.mark.parametrize("batch", [1, 4])
@pytest.mark.parametrize("num_sources", [2, 4])
def test_pose_mask_shapes_and_mask_range(hw, batch, num_sources):
    h, w = hw
    torch.manual_seed(0)
    net = PoseMaskNet(num_sources=num_sources)
    with torch.no_grad():
        poses, masks = net(torch.rand(batch, 3, h, w), torch.rand(batch, num_sources, 3, h, w))
    assert poses.shape == (batch, num_sources, 6) and poses.dtype == torch.float32
    assert len(masks) == 4
    for s, m in enumerate(masks):
        assert m.shape == (batch, num_sources, h >> s, w >> s)
        assert bool((m > 0).all()) and bool((m < 1).all())


def test_without_mask_returns_none_and_builds_no_decoder():
    with_mask, without = PoseMaskNet(2, with_mask=True), PoseMaskNet(2, with_mask=False)
    poses, masks = without(torch.rand(2, 3, 64, 96), torch.rand(2, 2, 3, 64, 96))
    assert masks is None and poses.shape == (2, 2, 6)
    assert without.upconvs is None and without.mask_heads is None
    assert count_parameters(without) < count_parameters(with_mask)
    # The pose branch is the same network either way.
    assert count_parameters(without) == count_parameters(with_mask) - count_parameters(with_mask.upconvs) \
        - count_parameters(with_mask.mask_heads)


def test_skips_add_parameters_and_change_the_masks():
    torch.manual_seed(0)
    skip, noskip = PoseMaskNet(2, skips=True), PoseMaskNet(2, skips=False)
    assert count_parameters(skip) > count_parameters(noskip)
    # The finest mask head sees upconv1 (16 ch) either way; the 1/2 head sees upconv2 (32) + conv1 (16).
    assert skip.mask_heads[1].in_channels == 48 and noskip.mask_heads[1].in_channels == 32
    # Same encoder and pose weights: identical poses, and only the skips can make the masks differ.
    shared = {k: v for k, v in skip.state_dict().items() if k.startswith(("encoder", "conv", "pose"))}
    noskip.load_state_dict(shared, strict=False)
    t, s = torch.rand(1, 3, 64, 96), torch.rand(1, 2, 3, 64, 96)
    with torch.no_grad():
        (p1, m1), (p2, m2) = skip(t, s), noskip(t, s)
    assert torch.equal(p1, p2)
    assert not torch.allclose(m1[1], m2[1], atol=1e-3)


def test_initial_poses_are_near_zero():
    torch.manual_seed(0)
    net = PoseMaskNet(4)
    poses, _ = net(torch.rand(3, 3, 128, 416), torch.rand(3, 4, 3, 128, 416))
    assert poses.abs().max() < 1e-3  # ~identity warps at the first step
    assert poses.abs().max() > 0  # but not a dead output layer


# ---------------------------------------------------------------- discriminator


@pytest.mark.parametrize("hw", SIZES)
def test_discriminator_gives_one_logit_per_image(hw):
    torch.manual_seed(0)
    disc = Discriminator(16)
    logits = disc(torch.rand(3, 3, *hw))
    assert logits.shape == (3,) and bool(torch.isfinite(logits).all())


def test_discriminator_widths_follow_dispnet():
    full = Discriminator(64)
    widths = [m.out_channels for m in full.features if isinstance(m, nn.Conv2d)]
    assert widths == [64, 128, 256, 256, 512, 512, 512, 512, 1024, 1024]
    half = Discriminator(32)
    assert [m.out_channels for m in half.features if isinstance(m, nn.Conv2d)] == [w // 2 for w in widths]
    assert [m.stride[0] for m in full.features if isinstance(m, nn.Conv2d)] == [2, 2, 2, 1, 2, 1, 2, 1, 2, 1]
    assert Discriminator(32)(torch.rand(2, 3, 32, 32)).shape == (2,)


# ---------------------------------------------------------------- all three together


def test_forward_backward_gives_finite_gradients_everywhere():
    torch.manual_seed(0)
    depth, pose, disc = DispResNet("resnet18"), PoseMaskNet(2), Discriminator(8)
    target, sources = torch.rand(2, 3, 64, 96), torch.rand(2, 2, 3, 64, 96)
    disps = depth(target)
    poses, masks = pose(target, sources)
    fake = target * disps[0] / 10  # any differentiable image built from the generator
    loss = sum(d.mean() for d in disps) + poses.square().sum() * 100 + sum(m.mean() for m in masks) \
        + disc(fake).sum()
    loss.backward()
    for name, net in (("depth", depth), ("pose", pose), ("disc", disc)):
        total = 0.0
        for pname, p in net.named_parameters():
            assert p.grad is not None, f"{name}.{pname} got no gradient"
            assert bool(torch.isfinite(p.grad).all()), f"{name}.{pname} has a non-finite gradient"
            total += float(p.grad.abs().sum())
        assert total > 0, f"{name}: all gradients are zero"
    # Every decoder conv and disparity/mask head is on a loss path.
    assert all(float(h.weight.grad.abs().sum()) > 0 for h in depth.disp_heads)
    assert all(float(h.weight.grad.abs().sum()) > 0 for h in pose.mask_heads)
    assert float(pose.pose_pred.weight.grad.abs().sum()) > 0


def test_channels_last_gives_the_same_outputs():
    torch.manual_seed(0)
    depth, pose, disc = DispResNet("resnet18").eval(), PoseMaskNet(2).eval(), Discriminator(8).eval()
    randomise_batchnorm(depth)
    t, s = torch.rand(2, 3, 64, 96), torch.rand(2, 2, 3, 64, 96)
    cl = torch.channels_last
    with torch.no_grad():
        ref = (depth(t), pose(t, s), disc(t))
        for m in (depth, pose, disc):
            m.to(memory_format=cl)
        got = (depth(t.contiguous(memory_format=cl)), pose(t.contiguous(memory_format=cl), s),
               disc(t.contiguous(memory_format=cl)))
    for a, b in zip(ref[0], got[0], strict=True):
        assert torch.allclose(a, b, atol=1e-4)
    assert torch.allclose(ref[1][0], got[1][0], atol=1e-5)
    for a, b in zip(ref[1][1], got[1][1], strict=True):
        assert torch.allclose(a, b, atol=1e-4)
    assert torch.allclose(ref[2], got[2], atol=1e-4)


def test_autocast_bf16_on_cpu_runs_all_networks():
    torch.manual_seed(0)
    depth, pose, disc = DispResNet("resnet18"), PoseMaskNet(2), Discriminator(8)
    t, s = torch.rand(1, 3, 64, 64), torch.rand(1, 2, 3, 64, 64)
    with torch.autocast("cpu", dtype=torch.bfloat16):
        disps = depth(t)
        poses, masks = pose(t, s)
        logits = disc(t)
    assert disps[0].shape == (1, 1, 64, 64) and masks[0].shape == (1, 2, 64, 64) and logits.shape == (1,)
    assert all(bool(torch.isfinite(v.float()).all()) for v in (*disps, poses, *masks, logits))


# ---------------------------------------------------------------- inference preparation


@pytest.mark.parametrize("encoder", ["resnet18", "resnet50"])
def test_batchnorm_folding_is_exact(encoder):
    torch.manual_seed(0)
    net = DispResNet(encoder).eval()
    randomise_batchnorm(net)
    x = torch.rand(2, 3, 64, 96)
    fused = prepare_for_inference(net, channels_last=True)
    assert not any(isinstance(m, nn.BatchNorm2d) for m in fused.modules())
    assert any(isinstance(m, nn.BatchNorm2d) for m in net.modules())  # the original is untouched
    assert not fused.training and not any(p.requires_grad for p in fused.parameters())
    with torch.no_grad():
        ref = net(x)
        got = fused(x.contiguous(memory_format=torch.channels_last))
        finest = finest_only(fused)(x)
    for a, b in zip(ref, got, strict=True):
        assert (a - b).abs().max() < 1e-4
    assert finest.shape == (2, 1, 64, 96) and (finest - ref[0]).abs().max() < 1e-4
    # Folding really changed the weights (the randomised BN is not an identity).
    assert not torch.allclose(fused.encoder.conv1.weight, net.encoder.conv1.weight)


def test_fold_batchnorm_refuses_train_mode_and_unknown_layouts():
    with pytest.raises(MgdepthError, match="eval"):
        fold_batchnorm(DispResNet("resnet18").train())
    odd = nn.Sequential(nn.BatchNorm2d(3), nn.Conv2d(3, 3, 1)).eval()  # BN before the conv
    with pytest.raises(MgdepthError, match="could not fold"):
        fold_batchnorm(odd)


def test_finest_only_exports_to_onnx_and_torchscript(tmp_path):
    ort = pytest.importorskip("onnxruntime")
    import warnings

    torch.manual_seed(0)
    net = DispResNet("resnet18", num_scales=4).eval()
    randomise_batchnorm(net)
    model = finest_only(prepare_for_inference(net, channels_last=False))
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        ref = net(x)[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        torch.onnx.export(model, (x,), str(tmp_path / "d.onnx"), dynamo=False, opset_version=17,
                          input_names=["images"], output_names=["disparity"])
        traced = torch.jit.freeze(torch.jit.trace(model, x))
    session = ort.InferenceSession(str(tmp_path / "d.onnx"), providers=["CPUExecutionProvider"])
    (out,) = session.run(None, {"images": x.numpy()})
    assert out.shape == (1, 1, 64, 96)
    assert abs(torch.from_numpy(out) - ref).max() < 1e-4
    with torch.no_grad():
        assert (traced(x) - ref).abs().max() < 1e-4


# ---------------------------------------------------------------- build_networks / Networks


def test_build_networks_follows_the_config():
    cfg = Config(depth_encoder="resnet18", disc_base_channels=8).validate()
    nets = build_networks(cfg)
    assert isinstance(nets, Networks) and set(nets.modules()) == {"depth", "pose", "disc"}
    assert nets.pose.num_sources == 2 and nets.pose.with_mask and nets.pose.skips
    assert nets.disc is not None and nets.disc.features[0].out_channels == 8
    gen = nets.generator_parameters()
    assert len(gen) == len(list(nets.depth.parameters())) + len(list(nets.pose.parameters()))
    assert sum(p.numel() for p in gen) == count_parameters(nets.depth) + count_parameters(nets.pose)
    assert nets.eval() is nets and not nets.depth.training and not nets.disc.training
    assert nets.train() is nets and nets.pose.training
    assert nets.to("cpu") is nets

    basic = build_networks(preset("basic"))
    assert basic.disc is None and set(basic.modules()) == {"depth", "pose"}
    assert basic.pose.upconvs is None and isinstance(basic.depth.encoder.layer1[0].conv3, nn.Conv2d)

    five = build_networks(Config(depth_encoder="resnet18", sequence_length=5, mask_skips=False,
                                 num_scales=3, channels_last=True).validate())
    assert five.pose.num_sources == 4 and not five.pose.skips and len(five.pose.mask_heads) == 3
    assert len(five.depth.disp_heads) == 3
    assert five.depth.encoder.conv1.weight.is_contiguous(memory_format=torch.channels_last)


def test_count_parameters_trainable_only():
    net = copy.deepcopy(Discriminator(8))
    total = count_parameters(net)
    assert total == sum(p.numel() for p in net.parameters()) > 0
    net.classifier.requires_grad_(False)
    assert count_parameters(net, trainable_only=True) == total - net.classifier.weight.numel() - 1


# ---------------------------------------------------------------- PoseResNet (pose_encoder=resnet18)


@pytest.mark.parametrize("num_sources", [2, 4])
@pytest.mark.parametrize("num_scales", [1, 4])
def test_pose_resnet_has_the_pose_mask_contract(num_sources, num_scales):
    torch.manual_seed(0)
    net = PoseResNet(num_sources=num_sources, num_scales=num_scales)
    with torch.no_grad():
        poses, masks = net(torch.rand(2, 3, 64, 96), torch.rand(2, num_sources, 3, 64, 96))
    assert poses.shape == (2, num_sources, 6) and poses.abs().max() < 0.05  # near identity at the start
    assert len(masks) == num_scales
    for s, m in enumerate(masks):
        assert m.shape == (2, num_sources, 64 >> s, 96 >> s)
        assert bool((m > 0).all()) and bool((m < 1).all())
    assert net.encoder.conv1.in_channels == 6  # one (target, source) pair per pass, as SC-SfMLearner


def test_pose_resnet_pose_of_a_source_depends_on_its_own_pair_only():
    torch.manual_seed(0)
    net = PoseResNet(num_sources=2, with_mask=False).eval()
    t, s = torch.rand(1, 3, 64, 96), torch.rand(1, 2, 3, 64, 96)
    changed = s.clone()
    changed[:, 1] = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        (p1, m1), (p2, _) = net(t, s), net(t, changed)
    assert m1 is None and net.mask_heads is None
    assert torch.equal(p1[:, 0], p2[:, 0]) and not torch.equal(p1[:, 1], p2[:, 1])


def test_pose_resnet_skips_and_gradients():
    torch.manual_seed(0)
    skip, noskip = PoseResNet(2, skips=True), PoseResNet(2, skips=False)
    assert count_parameters(skip) > count_parameters(noskip)
    t, s = torch.rand(2, 3, 64, 96), torch.rand(2, 2, 3, 64, 96)
    poses, masks = skip(t, s)
    (poses.square().sum() * 100 + sum(m.mean() for m in masks)).backward()
    for pname, p in skip.named_parameters():
        assert p.grad is not None and bool(torch.isfinite(p.grad).all()), pname
    assert all(float(h.weight.grad.abs().sum()) > 0 for h in skip.mask_heads)


def test_build_networks_picks_the_pose_encoder():
    cfg = preset("sc-sfmlearner")
    small = dict(depth_encoder="resnet18", height=64, width=96)
    paper_pose = apply_overrides(cfg, {**small, "pose_encoder": "posexpnet"})
    assert isinstance(build_networks(paper_pose).pose, PoseMaskNet)
    nets = build_networks(apply_overrides(cfg, small))  # the preset's own PoseNet: SC-SfMLearner's
    assert isinstance(nets.pose, PoseResNet) and nets.pose.mask_heads is None  # use_mask is off there
    with pytest.raises(MgdepthError, match="pose_encoder"):
        apply_overrides(Config(), {"pose_encoder": "vgg"}).validate()
