#!/usr/bin/env python
"""Make the peer-conversion reference fixtures by running the PEERS' OWN model code.

Run OUTSIDE the project's environment, with a venv that has torch + torchvision
(see tools/peer_fixtures/README.md):

    /work/peer_venv/bin/python tools/peer_fixtures/make_peer_fixtures.py \
        --sc-sfmlearner /work/peers/SC-SfMLearner-Release \
        --monodepth2 /work/peers/monodepth2 \
        --sc-depth /work/peers/sc_depth_pl \
        --out tests/fixtures/peers

The peers' code is imported from the given folders; nothing of it is copied into
this repository. Weights come from tests/fixtures/peers/seeded_weights.py (no
mgdepth import). For every model this writes <model>.layout.json and
<model>.outputs.npz; input PNGs are shared between models that use the same
preprocessing (named in each layout's "inputs").
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import subprocess
import sys
from collections import OrderedDict

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
REPO = os.path.dirname(os.path.dirname(HERE))
sys.path.insert(0, os.path.join(REPO, "tests", "fixtures", "peers"))
import seeded_weights as sw  # noqa: E402

KITTI = "/work/shared/data/kitti_sample/kitti_object_vis/training/image_2"
TARGET_REL = "kitti_sample/kitti_object_vis/training/image_2/000001.png"
SOURCE_REL = "kitti_sample/kitti_object_vis/training/image_2/000002.png"

SEEDS = {
    "sc_sfmlearner_resnet18": 1018,
    "sc_sfmlearner_resnet50": 1050,
    "monodepth2_mono_640x192": 2018,
    "sc_depth_v1_kitti": 3001,
    "sc_depth_v2_nyu": 3002,
    "sc_depth_v3_kitti": 3003,
    "torchvision_resnet18": 4018,
    "torchvision_resnet50": 4050,
}

# std_scale (see seeded_weights.py), recorded per entry in every layout:
# * the last conv of every residual branch (layerX.Y.conv2 of a BasicBlock, conv3 of a
#   Bottleneck) gets RESIDUAL_LAST_SCALE, otherwise activations double per block with
#   random (non-normalising) BN statistics and explode through ResNet-50;
# * the final disparity convs and the final pose conv get a scale calibrated once
#   (calibrate(): outputs are linear in that layer's weight and bias) so that the
#   pre-sigmoid logit has std DISP_LOGIT_STD and the pose 6-vector std POSE_VEC_STD;
#   the disparity conv biases also get a 'shift' that centres the finest logit at 0.
RESIDUAL_LAST_SCALE = 0.25
DISP_LOGIT_STD = 1.2
POSE_VEC_STD = 0.05


def damp_residuals(layout: list[dict]) -> None:
    import re

    names = {e["name"] for e in layout}
    for e in layout:
        m = re.search(r"layer\d\.\d+\.(conv\d)\.weight$", e["name"])
        if m:
            prefix = e["name"][: m.start(1)]
            last = "conv3" if prefix + "conv3.weight" in names else "conv2"
            if m.group(1) == last:
                e["std_scale"] = RESIDUAL_LAST_SCALE


def hooked(model: torch.nn.Module, modname: str, run):
    box = []
    h = model.get_submodule(modname).register_forward_hook(lambda m, i, o: box.append(o.detach().clone()))
    try:
        with torch.no_grad():
            run()
    finally:
        h.remove()
    return box[0]


def calibrate(model, layout, seed, pred, measure, target_std, center=False) -> float:
    """Set std_scale of the entries matching ``pred`` so that measure() has std target_std;
    with ``center``, also set a ``shift`` on their biases so that measure() has mean ~0."""
    for e in layout:
        if pred(e["name"]):
            e["std_scale"] = 1.0
            e.pop("shift", None)
    load_seeded(model, layout, seed)
    model.eval()
    v = measure()
    s = float(f"{target_std / float(v.float().std()):.3g}")
    for e in layout:
        if pred(e["name"]):
            e["std_scale"] = s
    if center:
        load_seeded(model, layout, seed)
        model.eval()
        m = float(measure().float().mean())
        for e in layout:
            if pred(e["name"]) and e["name"].endswith(".bias"):
                e["shift"] = round(-m, 4)
    load_seeded(model, layout, seed)
    model.eval()
    return s


# --------------------------------------------------------------------------- utils
def git_commit(path: str) -> str:
    f = os.path.join(path, "PEER_COMMIT")
    if os.path.exists(f):
        return open(f).read().strip()
    try:
        return subprocess.check_output(["git", "-C", path, "rev-parse", "HEAD"], text=True).strip()
    except Exception:
        return "unknown"


@contextlib.contextmanager
def peer_import(root: str, purge: tuple[str, ...]):
    """Import a peer's packages (models, networks, layers, ...) from ``root`` without
    letting same-named modules of another peer leak in."""

    def _purge():
        for m in list(sys.modules):
            if m.split(".")[0] in purge:
                del sys.modules[m]

    _purge()
    sys.path.insert(0, root)
    try:
        yield
    finally:
        sys.path.remove(root)
        _purge()


def metadata_of(sd) -> list:
    return [[k, dict(v).get("version")] for k, v in getattr(sd, "_metadata", {}).items()]


def save_png(path: str, arr_hwc_uint8: np.ndarray) -> None:
    Image.fromarray(arr_hwc_uint8, "RGB").save(path, optimize=True)


def load_png_uint8(path: str) -> np.ndarray:
    return np.asarray(Image.open(path).convert("RGB"), dtype=np.uint8)


def stats(name: str, t: torch.Tensor) -> dict:
    t = t.detach().float()
    return {
        "name": name,
        "min": float(t.min()),
        "max": float(t.max()),
        "mean": float(t.mean()),
        "std": float(t.std()),
    }


def load_seeded(model: torch.nn.Module, layout: list[dict], seed: int) -> None:
    sd = sw.seeded_state_dict(layout, seed)
    model.load_state_dict(sd, strict=True)


def _pretty(obj, ind: int = 0) -> str:
    flat = json.dumps(obj)
    if len(flat) + ind <= 110 or not isinstance(obj, (dict, list)) or not obj:
        return flat
    pad = " " * (ind + 1)
    if isinstance(obj, dict):
        items = [f"{pad}{json.dumps(k)}: {_pretty(v, ind + 1)}" for k, v in obj.items()]
        return "{\n" + ",\n".join(items) + "\n" + " " * ind + "}"
    items = [pad + _pretty(v, ind + 1) for v in obj]
    return "[\n" + ",\n".join(items) + "\n" + " " * ind + "]"


def write_json(path: str, obj: dict) -> None:
    """Plain JSON, one state-dict entry per line."""
    text = _pretty(obj)
    assert json.loads(text) == json.loads(json.dumps(obj))
    with open(path, "w") as f:
        f.write(text + "\n")


# ------------------------------------------------------------- preprocessing
def scipy_misc_imresize_bilinear(img_float32: np.ndarray, size_hw) -> np.ndarray:
    """scipy.misc.imresize(arr, (H, W)) with its default interp='bilinear', mode=None,
    reimplemented from SciPy 1.2's scipy/misc/pilutil.py (removed in SciPy 1.3):
    toimage() bytescales a non-uint8 array to uint8 (cmin=data.min(), cmax=data.max()),
    then PIL Image.resize((W, H), resample=2 == BILINEAR), then fromimage() -> uint8."""
    data = np.asarray(img_float32)
    if data.dtype != np.uint8:
        cmin, cmax = data.min(), data.max()
        cscale = cmax - cmin
        if cscale == 0:
            cscale = 1
        scale = 255.0 / cscale
        data = ((data - cmin) * scale + 0).clip(0, 255) + 0.5
        data = data.astype(np.uint8)
    im = Image.fromarray(data, "RGB")
    im = im.resize((size_hw[1], size_hw[0]), resample=Image.BILINEAR)
    return np.asarray(im, dtype=np.uint8)


# ------------------------------------------------------------------ SC-SfMLearner
def make_sc_sfmlearner(root: str, out: str) -> list[str]:
    import imageio.v2 as imageio
    from skimage.transform import resize as sk_resize

    commit = git_commit(root)
    H, W = 256, 832
    made = []
    with peer_import(root, ("models", "inverse_warp")):
        import models  # SC-SfMLearner-Release/models
        from inverse_warp import pose_vec2mat

        # preprocessing (run_inference.py:59-67): imread -> float32 -> scipy.misc.imresize -> /255 -> (x-0.45)/0.225
        imgs = {}
        sk_diff = {}
        for role, fn in (("target", "000001.png"), ("source", "000002.png")):
            img = imageio.imread(os.path.join(KITTI, fn)).astype(np.float32)
            u8 = scipy_misc_imresize_bilinear(img, (H, W))
            imgs[role] = u8
            # test_disp.py:110-117 / test_pose.py:55 use skimage.transform.resize instead (float output)
            sk = sk_resize(img, (H, W)).astype(np.float32)
            sk_diff[role] = float(np.abs(sk - u8.astype(np.float32)).max())
        save_png(os.path.join(out, "sc_sfmlearner.input.png"), imgs["target"])
        save_png(os.path.join(out, "sc_sfmlearner.source.png"), imgs["source"])
        made += ["sc_sfmlearner.input.png", "sc_sfmlearner.source.png"]

        def to_tensor(u8):
            img = np.transpose(u8.astype(np.float32), (2, 0, 1))
            return (torch.from_numpy(img).unsqueeze(0) / 255 - 0.45) / 0.225

        tgt = to_tensor(imgs["target"])
        src = to_tensor(imgs["source"])

        for layers in (18, 50):
            name = f"sc_sfmlearner_resnet{layers}"
            seed = SEEDS[name]
            disp_net = models.DispResNet(layers, False)
            pose_net = models.PoseResNet(18, False)
            disp_sd = disp_net.state_dict()
            pose_sd = pose_net.state_dict()
            disp_layout = sw.layout_from_state_dict(disp_sd)
            pose_layout = sw.layout_from_state_dict(pose_sd)
            damp_residuals(disp_layout)
            damp_residuals(pose_layout)
            # final disparity convs = decoder.decoder.{10..13} (convs[("dispconv", s)], s=0..3)
            calibrate(
                disp_net,
                disp_layout,
                seed,
                lambda n: n.startswith("decoder.decoder.") and n.split(".")[2] in ("10", "11", "12", "13"),
                lambda: hooked(disp_net, "decoder.decoder.10", lambda: disp_net(tgt)),
                DISP_LOGIT_STD,
                center=True,
            )
            calibrate(
                pose_net,
                pose_layout,
                seed,
                lambda n: n.startswith("decoder.net.3."),
                lambda: pose_net(tgt, src).detach(),
                POSE_VEC_STD,
            )
            load_seeded(disp_net, disp_layout, seed)
            load_seeded(pose_net, pose_layout, seed)
            disp_net.eval()
            pose_net.eval()
            with torch.no_grad():
                disp = disp_net(tgt)  # eval: outputs[0], [1,1,H,W], = 10*sigmoid(x)+0.01
                depth = 1 / disp  # test_disp.py:162, run_inference.py:78
                pose = pose_net(tgt, src)  # [1,6] = (tx,ty,tz,rx,ry,rz); test_pose.py:70, train.py:441
                pose_mat34 = pose_vec2mat(pose)  # euler; [1,3,4]
                pose_inv = pose_net(src, tgt)  # train.py:442 poses_inv
            T = np.eye(4, dtype=np.float32)
            T[:3, :] = pose_mat34[0].numpy()
            Tinv = np.eye(4, dtype=np.float32)
            Tinv[:3, :] = pose_vec2mat(pose_inv)[0].numpy()
            np.savez_compressed(
                os.path.join(out, f"{name}.outputs.npz"),
                disp=disp[0, 0].numpy().astype(np.float32),
                pose_vec=pose[0].numpy().astype(np.float32),
                pose_T=T,
                pose_vec_inv=pose_inv[0].numpy().astype(np.float32),
                pose_T_inv=Tinv,
            )
            files = [
                {
                    "file": "dispnet_model_best.pth.tar",
                    "part": "disp_net",
                    "object": {"epoch": 1, "state_dict": "@state_dict:disp_net"},
                    "metadata": {"disp_net": metadata_of(disp_sd)},
                    "source": "train.py:219-226 ({'epoch': epoch+1, 'state_dict': disp_net.module.state_dict()}, "
                    "DataParallel .module so no 'module.' prefix); utils.py:57-66 "
                    "(torch.save to dispnet_checkpoint.pth.tar, copied to dispnet_model_best.pth.tar)",
                },
                {
                    "file": "exp_pose_model_best.pth.tar",
                    "part": "pose_net",
                    "object": {"epoch": 1, "state_dict": "@state_dict:pose_net"},
                    "metadata": {"pose_net": metadata_of(pose_sd)},
                    "source": "train.py:219-226; utils.py:57-66 (exp_pose_checkpoint.pth.tar / exp_pose_model_best.pth.tar)",
                },
            ]
            layout = {
                "model": name,
                "peer": {"repo": "JiawangBian/SC-SfMLearner-Release", "commit": commit},
                "seed": seed,
                "seed_note": "weights = seeded_weights.seeded_state_dict(state_dict_layouts[part], seed); "
                "std_scale on the final convs as recorded per entry",
                "files": files,
                "state_dict_layouts": {"disp_net": disp_layout, "pose_net": pose_layout},
                "architecture": {
                    "disp_net": f"models.DispResNet({layers}, False) (models/DispResNet.py:104-121): "
                    f"ResnetEncoder(num_layers={layers}, num_input_images=1) = torchvision resnet{layers} "
                    "(fc kept in the state dict: encoder.encoder.fc.*) + DepthDecoder "
                    "(ReflectionPad+3x3 conv, ELU, NEAREST x2 upsampling, skips; num_ch_dec 16,32,64,128,256); "
                    "disp = 10*sigmoid(dispconv)+0.01 (DispResNet.py:53-54,98); eval returns outputs[0] (finest scale)",
                    "pose_net": "models.PoseResNet(18, False) (models/PoseResNet.py; train.py:155 and test_pose.py:37 always use 18): "
                    "ResnetEncoder(18, num_input_images=2) -> ResNetMultiImageInput (conv1 6->64) + PoseDecoder "
                    "(squeeze 1x1 -> relu, 3x3, relu, 3x3, relu, 1x1 -> 6; mean over H,W; *0.01)",
                    "key_prefixes": {
                        "disp_net": ["encoder.encoder.", "decoder.decoder.<i>.conv.conv."],
                        "pose_net": ["encoder.encoder.", "decoder.net.<0..3>."],
                    },
                    "decoder_index_map": "decoder.decoder.<i>: i=0..9 are (upconv,4,0),(upconv,4,1),(upconv,3,0),...,(upconv,0,1) "
                    "(ConvBlock -> .conv.conv.{weight,bias}); i=10..13 are (dispconv,0..3) "
                    "(Conv3x3 -> .conv.{weight,bias}) — order of the convs OrderedDict, DispResNet.py:65-82",
                    "pose_decoder_index_map": "decoder.net.0 = squeeze(512->256,1x1), net.1 = pose0 (256->256,3x3), "
                    "net.2 = pose1 (3x3), net.3 = pose2 (256->6,1x1) (PoseResNet.py:165-173)",
                },
                "input_size_hw": [H, W],
                "inputs": {
                    "target": "sc_sfmlearner.input.png",
                    "source": "sc_sfmlearner.source.png",
                    "target_photo": TARGET_REL,
                    "source_photo": SOURCE_REL,
                },
                "preprocessing": {
                    "source": "run_inference.py:59-67 (test_disp.py:110-117 and test_pose.py:53-62 differ only in the resize)",
                    "read": "imageio.imread(file).astype(np.float32) (RGB, HWC)",
                    "resize": "scipy.misc.imresize(img, (256, 832)) (default interp='bilinear'); only if size differs",
                    "resize_substitute": "scipy.misc.imresize was removed in SciPy 1.3; reimplemented from SciPy 1.2 "
                    "pilutil.py: bytescale(float img) to uint8 (min..max -> 0..255; identity here "
                    "because 000001/000002 span exactly 0..255) then PIL Image.resize((W,H), BILINEAR) "
                    "-> uint8. The PNG is that uint8 result, exact.",
                    "resize_alternative": "test_disp.py/test_pose.py use skimage.transform.resize(img,(256,832)) "
                    "(bilinear, anti_aliasing, float output, not stored); max |skimage - png| "
                    f"over pixels: target {sk_diff['target']:.3f}, source {sk_diff['source']:.3f} (0..255 scale)",
                    "to_tensor": "np.transpose(img,(2,0,1)); torch.from_numpy(img).unsqueeze(0)",
                    "normalisation": "(x/255 - 0.45)/0.225, done OUTSIDE the network (run_inference.py:67)",
                    "pillow_version": Image.__version__
                    if hasattr(Image, "__version__")
                    else __import__("PIL").__version__,
                },
                "depth_mapping": "disp = DispResNet output = 10*sigmoid(logit)+0.01 (range 0.01..10.01); depth = 1/disp "
                "(test_disp.py:162 predictions[j] = 1/pred_disp; run_inference.py:78). No scaling; "
                "eval_depth.py median-scales against GT.",
                "pose_convention": {
                    "call": "pose = pose_net(tgt_img, ref_img) -> [B,6] (tx,ty,tz,rx,ry,rz), train.py:441 / "
                    "compute_pose (test_pose.py:116-122); poses_inv = pose_net(ref_img, tgt_img) (train.py:442)",
                    "frame_order": "img1 = target (000001), img2 = source/ref (000002); torch.cat([img1,img2],1) "
                    "(PoseResNet.py:204-205)",
                    "to_matrix": "inverse_warp.pose_vec2mat(pose, rotation_mode='euler') -> [B,3,4] [R|t] with "
                    "R = euler2mat(rx,ry,rz) (inverse_warp.py:77-114,139-154); stored as 4x4 pose_T",
                    "meaning": "pose_T maps target-camera coordinates to source-camera coordinates: "
                    "X_src = R X_tgt + t (inverse_warp2: proj_cam_to_src_pixel = K @ pose_mat applied to "
                    "target cam points, inverse_warp.py:230-262, pose documented 'from target to source')",
                    "test_pose_accumulation": "test_pose.py:70-75: pose_net(img[i], img[i+1]); global_pose = global_pose @ inv(pose_mat)",
                    "pose_vec_inv": "pose_net(source, target) and its matrix pose_T_inv are also stored",
                },
                "outputs": {
                    "file": f"{name}.outputs.npz",
                    "disp": "[256,832] float32, disp_net(normalised input.png) finest scale",
                    "depth": "NOT stored (size): depth = 1/disp computed in float32 (torch: 1 / disp)",
                    "pose_vec": "[6] pose_net(target, source)",
                    "pose_T": "[4,4] pose_vec2mat(pose_vec) padded with [0,0,0,1]",
                    "pose_vec_inv": "[6] pose_net(source, target)",
                    "pose_T_inv": "[4,4]",
                },
                "output_stats": [stats("disp", disp), stats("depth", depth), stats("pose_vec", pose)],
                "notes": [
                    "ResnetEncoder with num_input_images=1 calls torchvision.models.resnet<N>(pretrained) "
                    "positionally (models/resnet_encoder.py:82); torchvision 0.29 maps the positional False to "
                    "weights=None with a deprecation warning.",
                    "Pretrained init (train.py --with-pretrain): single-image encoder = torchvision ImageNet "
                    "weights; pose encoder = resnet_multiimage_input: model_zoo.load_url(model_urls[...]) with "
                    "conv1.weight repeated x2 along dim 1 and divided by 2 (resnet_encoder.py:54-58). "
                    "torchvision 0.29 no longer has torchvision.models.resnet.model_urls.",
                    "BatchNorm2d: default eps=1e-5, momentum=0.1, affine, track_running_stats; eval mode uses running stats.",
                ],
            }
            write_json(os.path.join(out, f"{name}.layout.json"), layout)
            made += [f"{name}.layout.json", f"{name}.outputs.npz"]
            print(name, layout["output_stats"])
    return made


# --------------------------------------------------------------------- monodepth2
def make_monodepth2(root: str, out: str) -> list[str]:
    from torchvision import transforms

    commit = git_commit(root)
    name = "monodepth2_mono_640x192"
    seed = SEEDS[name]
    H, W = 192, 640
    made = []
    with peer_import(root, ("networks", "layers", "utils", "kitti_utils")):
        import networks
        from layers import disp_to_depth, transformation_from_parameters

        encoder = networks.ResnetEncoder(18, False)  # test_simple.py:81
        depth_decoder = networks.DepthDecoder(num_ch_enc=encoder.num_ch_enc, scales=range(4))  # :93-94
        pose_encoder = networks.ResnetEncoder(18, False, 2)  # evaluate_pose.py:72 / trainer.py:66-69
        pose_decoder = networks.PoseDecoder(
            pose_encoder.num_ch_enc, 1, 2
        )  # evaluate_pose.py:75 / trainer.py:74-77
        parts = OrderedDict(
            encoder=encoder, depth=depth_decoder, pose_encoder=pose_encoder, pose=pose_decoder
        )
        sds = {k: m.state_dict() for k, m in parts.items()}
        layouts = {k: sw.layout_from_state_dict(sd) for k, sd in sds.items()}
        damp_residuals(layouts["encoder"])
        damp_residuals(layouts["pose_encoder"])
        for k, m in parts.items():
            load_seeded(m, layouts[k], seed)
            m.eval()

        # test_simple.py:125-128
        def prep(fn):
            im = Image.open(os.path.join(KITTI, fn)).convert("RGB")
            ow, oh = im.size
            im = im.resize((W, H), Image.LANCZOS)
            return np.asarray(im, dtype=np.uint8), (oh, ow)

        tgt_u8, (oh, ow) = prep("000001.png")
        src_u8, _ = prep("000002.png")
        save_png(os.path.join(out, "monodepth2_640x192.input.png"), tgt_u8)
        save_png(os.path.join(out, "monodepth2_640x192.source.png"), src_u8)
        made += ["monodepth2_640x192.input.png", "monodepth2_640x192.source.png"]
        tt = transforms.ToTensor()
        tgt = tt(
            Image.fromarray(load_png_uint8(os.path.join(out, "monodepth2_640x192.input.png")))
        ).unsqueeze(0)
        src = tt(
            Image.fromarray(load_png_uint8(os.path.join(out, "monodepth2_640x192.source.png")))
        ).unsqueeze(0)
        with torch.no_grad():
            feats_t = encoder(tgt)
        calibrate(
            depth_decoder,
            layouts["depth"],
            seed,
            lambda n: n.split(".")[1] in ("10", "11", "12", "13"),
            lambda: hooked(depth_decoder, "decoder.10", lambda: depth_decoder(feats_t)),
            DISP_LOGIT_STD,
            center=True,
        )
        with torch.no_grad():
            pf = [pose_encoder(torch.cat([tgt, src], 1))]
        calibrate(
            pose_decoder,
            layouts["pose"],
            seed,
            lambda n: n.startswith("net.3."),
            lambda: torch.cat([t.flatten() for t in pose_decoder(pf)]),
            POSE_VEC_STD,
        )

        with torch.no_grad():
            outputs = depth_decoder(encoder(tgt))
            disp = outputs[("disp", 0)]
            disp_resized = F.interpolate(disp, (oh, ow), mode="bilinear", align_corners=False)  # :136-137
            scaled_disp, depth = disp_to_depth(disp, 0.1, 100)  # :141
            scaled_disp_full, depth_full = disp_to_depth(disp_resized, 0.1, 100)
            # evaluate_pose.py:94-100: frames [0, 1] concatenated in order, invert=False
            aa, tr = pose_decoder([pose_encoder(torch.cat([tgt, src], 1))])
            T_fwd = transformation_from_parameters(aa[:, 0], tr[:, 0])
            # trainer.py:276-295 for a frame id < 0: inputs [f_i, 0] (temporal order), invert=True
            aa_b, tr_b = pose_decoder([pose_encoder(torch.cat([src, tgt], 1))])
            T_bwd = transformation_from_parameters(aa_b[:, 0], tr_b[:, 0], invert=True)

        np.savez_compressed(
            os.path.join(out, f"{name}.outputs.npz"),
            disp=disp[0, 0].numpy().astype(np.float32),
            disp_full_sub4=disp_resized[0, 0, ::4, ::4].numpy().astype(np.float32),
            depth_full_sub4=depth_full[0, 0, ::4, ::4].numpy().astype(np.float32),
            full_size_hw=np.array([oh, ow], dtype=np.int64),
            axisangle=aa[0].numpy().astype(np.float32),  # [2,1,3]
            translation=tr[0].numpy().astype(np.float32),  # [2,1,3]
            pose_T=T_fwd[0].numpy().astype(np.float32),
            axisangle_src_first=aa_b[0].numpy().astype(np.float32),
            translation_src_first=tr_b[0].numpy().astype(np.float32),
            pose_T_src_first_inverted=T_bwd[0].numpy().astype(np.float32),
        )
        files = [
            {
                "file": "encoder.pth",
                "part": "encoder",
                "object": {
                    "@flat_state_dict": "encoder",
                    "extra": {"height": H, "width": W, "use_stereo": False},
                },
                "metadata": {"encoder": metadata_of(sds["encoder"])},
                "source": "trainer.py:585-600 save_model: to_save = model.state_dict(); for 'encoder' add "
                "to_save['height'], ['width'], ['use_stereo'] (after the tensors); torch.save. "
                "test_simple.py:82-88 reads height/width and filters keys in encoder.state_dict()",
            },
            {
                "file": "depth.pth",
                "part": "depth",
                "object": "@state_dict:depth",
                "metadata": {"depth": metadata_of(sds["depth"])},
                "source": "trainer.py:593-600 (plain state dict)",
            },
            {
                "file": "pose_encoder.pth",
                "part": "pose_encoder",
                "object": "@state_dict:pose_encoder",
                "metadata": {"pose_encoder": metadata_of(sds["pose_encoder"])},
                "source": "trainer.py:593-600",
            },
            {
                "file": "pose.pth",
                "part": "pose",
                "object": "@state_dict:pose",
                "metadata": {"pose": metadata_of(sds["pose"])},
                "source": "trainer.py:593-600",
            },
        ]
        layout = {
            "model": name,
            "peer": {"repo": "nianticlabs/monodepth2", "commit": commit},
            "seed": seed,
            "files": files,
            "state_dict_layouts": layouts,
            "architecture": {
                "encoder": "networks.ResnetEncoder(18, False) (test_simple.py:81; networks/resnet_encoder.py:62-98): "
                "torchvision resnet18 as .encoder (fc kept: encoder.fc.*); NORMALISES INSIDE forward: "
                "x = (input - 0.45)/0.225 (resnet_encoder.py:89)",
                "depth": "networks.DepthDecoder(num_ch_enc, scales=range(4)) (test_simple.py:93-94, trainer.py:59-60 "
                "with default scales [0,1,2,3]); NEAREST x2 upsampling (layers.py upsample); "
                "outputs[('disp', s)] = sigmoid(dispconv) in [0,1] (depth_decoder.py:63); no alpha/beta",
                "pose_encoder": "networks.ResnetEncoder(18, False, num_input_images=2) (trainer.py:66-69 for "
                "pose_model_type 'separate_resnet' with pose_model_input 'pairs' -> num_pose_frames=2 "
                "(trainer.py:45); evaluate_pose.py:72) -> ResNetMultiImageInput conv1 6->64",
                "pose": "networks.PoseDecoder(num_ch_enc, num_input_features=1, num_frames_to_predict_for=2) "
                "(trainer.py:74-77, evaluate_pose.py:75): last conv 256->12; out = 0.01*mean.view(-1,2,1,6); "
                "axisangle = out[...,:3], translation = out[...,3:] (pose_decoder.py:47-54)",
                "key_prefixes": {
                    "encoder": ["encoder."],
                    "depth": ["decoder.<i>.conv.conv.", "decoder.<10..13>.conv."],
                    "pose_encoder": ["encoder."],
                    "pose": ["net.<0..3>."],
                },
                "decoder_index_map": "decoder.<i>: i=0..9 = (upconv,4,0),(upconv,4,1),...,(upconv,0,1); "
                "i=10..13 = (dispconv,0..3) (depth_decoder.py:30-47)",
            },
            "input_size_hw": [H, W],
            "inputs": {
                "target": "monodepth2_640x192.input.png",
                "source": "monodepth2_640x192.source.png",
                "target_photo": TARGET_REL,
                "source_photo": SOURCE_REL,
            },
            "preprocessing": {
                "source": "test_simple.py:125-132",
                "read": "PIL.Image.open(path).convert('RGB')",
                "resize": "input_image.resize((feed_width, feed_height), pil.LANCZOS) with feed size from "
                "encoder.pth['height'/'width'] = 192/640 for mono_640x192",
                "to_tensor": "torchvision transforms.ToTensor() -> float in [0,1]",
                "normalisation": "inside the encoder: (x - 0.45)/0.225 (networks/resnet_encoder.py:89)",
                "pillow_version": __import__("PIL").__version__,
                "pose_input_note": "evaluate_pose.py feeds KITTIOdomDataset color_aug (is_train=False: no aug) "
                "resized by the dataset's transforms.Resize (ANTIALIAS); here the same "
                "LANCZOS-resized PNGs as test_simple.py are used for the pose pair",
            },
            "depth_mapping": "test_simple.py:141 scaled_disp, depth = disp_to_depth(disp, 0.1, 100): "
            "scaled_disp = 1/100 + (1/0.1 - 1/100)*disp; depth = 1/scaled_disp (layers.py:16-25). "
            "disp_resized = F.interpolate(disp, (orig_h, orig_w), bilinear, align_corners=False) "
            "(test_simple.py:136-137) is used for the colour map; --pred_metric_depth multiplies "
            "depth by STEREO_SCALE_FACTOR=5.4 (stereo models only).",
            "pose_convention": {
                "evaluate_pose": "evaluate_pose.py:87-100: frame_ids [0, 1]; input torch.cat([frame0, frame1], 1); "
                "axisangle, translation = pose_decoder([pose_encoder(x)]); "
                "T = transformation_from_parameters(axisangle[:, 0], translation[:, 0]) (invert=False)",
                "this_fixture": "frame 0 = target 000001, frame +1 = source 000002 -> pose_T (invert=False); "
                "trainer.py:276-295 does the same for f_i > 0 ([0, f_i], invert=False) and for "
                "f_i < 0 feeds [f_i, 0] with invert=True: stored as *_src_first / pose_T_src_first_inverted "
                "(source treated as frame -1)",
                "to_matrix": "layers.py:28-45 transformation_from_parameters: R = rot_from_axisangle(axisangle) "
                "(layers.py:64+), t = translation; M = T(t) @ R, or if invert: R^T @ T(-t)",
                "meaning": "trainer.py:358-380 generate_images_pred: cam_points of frame 0 are projected with "
                "T = outputs[('cam_T_cam', 0, f_i)] into frame f_i, i.e. T maps frame-0 (target) camera "
                "coordinates to frame-f_i (source) camera coordinates",
                "second_frame_ignored": "PoseDecoder predicts 2 frames; only [:, 0] is used",
            },
            "outputs": {
                "file": f"{name}.outputs.npz",
                "disp": "[192,640] sigmoid output outputs[('disp',0)]",
                "scaled_disp/depth": "NOT stored (size): scaled_disp, depth = layers.disp_to_depth(disp, 0.1, 100) "
                "in float32 torch: 1/100 + (1/0.1 - 1/100) * disp, then 1/scaled_disp",
                "disp_full_sub4": "disp bilinearly upsampled to the photo size (375x1242), then [::4, ::4] -> [94,311]",
                "depth_full_sub4": "disp_to_depth(disp_full,0.1,100)[1][::4, ::4]",
                "axisangle/translation": "[2,1,3] each, pose decoder raw output for cat([target, source])",
                "pose_T": "[4,4] transformation_from_parameters(axisangle[:,0], translation[:,0])",
                "axisangle_src_first/translation_src_first/pose_T_src_first_inverted": "cat([source, target]), invert=True",
            },
            "output_stats": [
                stats("disp", disp),
                stats("depth", depth),
                stats("axisangle", aa),
                stats("translation", tr),
            ],
            "notes": [
                "The mono_640x192 release files are encoder.pth (with height/width/use_stereo), depth.pth, "
                "pose_encoder.pth, pose.pth (trainer.py:585-600).",
                "test_simple.py:87 keeps only keys present in encoder.state_dict() (drops height/width/use_stereo).",
            ],
        }
        write_json(os.path.join(out, f"{name}.layout.json"), layout)
        made += [f"{name}.layout.json", f"{name}.outputs.npz"]
        print(name, layout["output_stats"])
    return made


# --------------------------------------------------------------------- sc_depth_pl
def pl173_loops(epoch: int, steps: int) -> dict:
    """The 'loops' entry of a PyTorch Lightning 1.7.3 checkpoint, reconstructed from
    reading pytorch_lightning 1.7.3 (trainer/connectors/checkpoint_connector.py:481-487,
    loops/loop.py:274-301, loops/*/ __init__ attribute order, trainer/progress.py)."""

    def rc(n):
        return {"ready": n, "completed": n}

    def proc(n):
        return {"ready": n, "completed": n, "started": n, "processed": n}

    def progress(n, kind=proc):
        return {"total": kind(n), "current": kind(n)}

    def batch_progress(n):
        return {"total": proc(n), "current": proc(0), "is_last_batch": False}

    def eval_loop():
        return {
            "state_dict": {},
            "dataloader_progress": progress(0, rc),
            "epoch_loop.state_dict": {},
            "epoch_loop.batch_progress": batch_progress(0),
        }

    fit = {
        "state_dict": {},
        "epoch_loop.state_dict": {"_batches_that_stepped": steps},
        "epoch_loop.batch_progress": batch_progress(steps),
        "epoch_loop.scheduler_progress": progress(0, rc),
        "epoch_loop.batch_loop.state_dict": {},
        "epoch_loop.batch_loop.optimizer_loop.state_dict": {},
        "epoch_loop.batch_loop.optimizer_loop.optim_progress": {
            "optimizer": {
                "step": progress(steps, rc),
                "zero_grad": progress(steps, lambda n: {"ready": n, "completed": n, "started": n}),
            },
            "optimizer_position": 0,
        },
        "epoch_loop.batch_loop.manual_loop.state_dict": {},
        "epoch_loop.batch_loop.manual_loop.optim_step_progress": progress(0, rc),
        "epoch_loop.val_loop.state_dict": {},
        "epoch_loop.val_loop.dataloader_progress": progress(epoch, rc),
        "epoch_loop.val_loop.epoch_loop.state_dict": {},
        "epoch_loop.val_loop.epoch_loop.batch_progress": batch_progress(0),
        "epoch_progress": progress(epoch),
    }
    pred = {
        "state_dict": {},
        "dataloader_progress": progress(0, rc),
        "epoch_loop.state_dict": {},
        "epoch_loop.batch_progress": progress(0),
    }
    return {"fit_loop": fit, "validate_loop": eval_loop(), "test_loop": eval_loop(), "predict_loop": pred}


def namespace_json(ns: argparse.Namespace) -> dict:
    return {"__class__": {"module": "argparse", "name": "Namespace"}, "fields": dict(vars(ns))}


def make_sc_depth(root: str, out: str) -> list[str]:
    import cv2
    import imageio.v2 as imageio

    commit = git_commit(root)
    made = []
    with peer_import(root, ("models", "losses", "config", "datasets")):
        import datasets.custom_transforms as custom_transforms
        from config import get_opts, get_training_size
        from losses.inverse_warp import pose_vec2mat
        from models.DepthNet import DepthNet
        from models.PoseNet import PoseNet
        from models.RectifyNet import RectifyNet

        prepared = {}

        def prep(dataset_name: str):
            if dataset_name in prepared:
                return prepared[dataset_name]
            size = get_training_size(dataset_name)  # config.py:83-94
            H, W = size
            tag = f"sc_depth_{H}x{W}"
            u8s, qerr = {}, {}
            for role, fn in (("target", "000001.png"), ("source", "000002.png")):
                img = imageio.imread(os.path.join(KITTI, fn)).astype(np.float32)  # inference.py:67
                rs = cv2.resize(
                    img, dsize=(W, H), interpolation=cv2.INTER_LINEAR
                )  # custom_transforms.py:120-121
                u8 = np.clip(np.round(rs), 0, 255).astype(np.uint8)
                qerr[role] = float(np.abs(rs - u8.astype(np.float32)).max())
                u8s[role] = u8
            save_png(os.path.join(out, f"{tag}.input.png"), u8s["target"])
            save_png(os.path.join(out, f"{tag}.source.png"), u8s["source"])
            made.extend([f"{tag}.input.png", f"{tag}.source.png"])
            tf = custom_transforms.Compose([custom_transforms.ArrayToTensor(), custom_transforms.Normalize()])
            tens = {}
            for role in ("target", "source"):
                arr = load_png_uint8(
                    os.path.join(out, f"{tag}.{'input' if role == 'target' else 'source'}.png")
                )
                tens[role] = tf([arr.astype(np.float32)])[0][0].unsqueeze(
                    0
                )  # inference.py:68 (resize already done)
            prepared[dataset_name] = (H, W, tag, tens, qerr)
            return prepared[dataset_name]

        for version, config in (
            ("v1", "configs/v1/kitti_raw.txt"),
            ("v2", "configs/v2/nyu.txt"),
            ("v3", "configs/v3/kitti_raw.txt"),
        ):
            old_argv, old_cwd = sys.argv, os.getcwd()
            os.chdir(root)
            sys.argv = [
                "train.py",
                "--config",
                config,
                "--dataset_dir",
                "datasets/" + ("kitti" if "kitti" in config else "nyu"),
            ]
            try:
                hparams = get_opts()  # config.py:4-80 via configargparse
            finally:
                sys.argv = old_argv
                os.chdir(old_cwd)
            name = f"sc_depth_{version}_{'kitti' if 'kitti' in config else 'nyu'}"
            seed = SEEDS[name]
            H, W, tag, tens, qerr = prep(hparams.dataset_name)

            # The LightningModule (SC_Depth.py:11-18, SC_DepthV2.py:13-21, SC_DepthV3.py:12-19) registers
            # depth_net, pose_net (and rectify_net for v2) in that order; its state_dict is theirs, prefixed.
            system = torch.nn.Module()
            system.depth_net = DepthNet(hparams.resnet_layers, pretrained=False)
            system.pose_net = PoseNet(pretrained=False)
            if version == "v2":
                system.rectify_net = RectifyNet(pretrained=False)
            # Built with pretrained=True by the peer (DepthNet/PoseNet default) -> would download ImageNet
            # weights; irrelevant for the layout, and every tensor is overwritten by the seeded dict.
            sd = system.state_dict()
            lay = sw.layout_from_state_dict(sd)
            damp_residuals(lay)
            tg, sr = tens["target"], tens["source"]
            calibrate(
                system,
                lay,
                seed,
                lambda n: n.startswith("depth_net.decoder.dispconvs."),
                lambda: hooked(system, "depth_net.decoder.dispconvs.0", lambda: system.depth_net(tg)),
                DISP_LOGIT_STD,
                center=True,
            )
            calibrate(
                system,
                lay,
                seed,
                lambda n: n.startswith("pose_net.decoder.convs_pose.2."),
                lambda: system.pose_net(tg, sr).detach(),
                POSE_VEC_STD,
            )
            if version == "v2":
                calibrate(
                    system,
                    lay,
                    seed,
                    lambda n: n.startswith("rectify_net.decoder.convs_pose.2."),
                    lambda: system.rectify_net(tg, sr).detach(),
                    POSE_VEC_STD,
                )
            system.eval()
            with torch.no_grad():
                depth = system.depth_net(tens["target"])  # inference.py:69, DepthNet returns depth
                disp = 1.0 / depth
                pose = system.pose_net(tens["target"], tens["source"])  # SC_Depth.py:35
                pose_inv = system.pose_net(tens["source"], tens["target"])  # SC_Depth.py:36
                T = np.eye(4, dtype=np.float32)
                T[:3] = pose_vec2mat(pose)[0].numpy()
                Ti = np.eye(4, dtype=np.float32)
                Ti[:3] = pose_vec2mat(pose_inv)[0].numpy()
                extra = {}
                if version == "v2":
                    rot = system.rectify_net(tens["target"], tens["source"])  # SC_DepthV2.py:33
                    extra["rectify_rot"] = rot[0].numpy().astype(np.float32)
            np.savez_compressed(
                os.path.join(out, f"{name}.outputs.npz"),
                depth=depth[0, 0].numpy().astype(np.float32),
                pose_vec=pose[0].numpy().astype(np.float32),
                pose_T=T,
                pose_vec_inv=pose_inv[0].numpy().astype(np.float32),
                pose_T_inv=Ti,
                **extra,
            )
            ckpt = OrderedDict(
                [
                    ("epoch", 99),
                    ("global_step", 100000),
                    ("pytorch-lightning_version", "1.7.3"),
                    ("state_dict", "@state_dict:system"),
                    ("loops", pl173_loops(99, 100000)),
                    ("hparams_name", "kwargs"),
                    ("hyper_parameters", {"hparams": namespace_json(hparams)}),
                ]
            )
            files = [
                {
                    "file": "epoch=99-val_loss=0.1000.ckpt",
                    "part": "system",
                    "object": ckpt,
                    "metadata": {"system": metadata_of(sd)},
                    "source": "train.py:34-40 ModelCheckpoint(filename='{epoch}-{val_loss:.4f}', save_last=True "
                    "(also last.ckpt), save_weights_only=True); pytorch-lightning==1.7.3 (requirements.txt) "
                    "trainer/connectors/checkpoint_connector.py:353-446 dump_checkpoint(weights_only=True): "
                    "epoch, global_step, pytorch-lightning_version, state_dict, loops, then hparams_name "
                    "('kwargs': utilities/parsing.py:246-249, save_hyperparameters() with no args) and "
                    "hyper_parameters = dict(model.hparams) = {'hparams': argparse.Namespace} (the Namespace "
                    "passed to SC_Depth(hparams); AttributeDict is converted to a plain dict at "
                    "checkpoint_connector.py:421); no callbacks/optimizer_states/lr_schedulers because "
                    "weights_only; written with torch.save into BytesIO (utilities/cloud_io.py:55-68)",
                }
            ]
            layout = {
                "model": name,
                "peer": {
                    "repo": "JiawangBian/sc_depth_pl",
                    "commit": commit,
                    "model_version": version,
                    "config": config,
                },
                "seed": seed,
                "files": files,
                "state_dict_layouts": {"system": lay},
                "hyper_parameters_class": {
                    "path": "hyper_parameters['hparams']",
                    "module": "argparse",
                    "name": "Namespace",
                    "note": "torch.load(weights_only=True) refuses it unless allow-listed: "
                    "torch.serialization.add_safe_globals([argparse.Namespace])",
                },
                "loops_note": "the 'loops' value is reconstructed from the PL 1.7.3 source (plain dicts/ints/bools); "
                "its counters are illustrative",
                "architecture": {
                    "depth_net": "models.DepthNet(resnet_layers=18) (models/DepthNet.py:121-135): ResnetEncoder "
                    "(models/resnet_encoder.py; torchvision resnet18, fc kept) + DepthDecoder with "
                    "BILINEAR x2 upsampling align_corners=False (DepthNet.py:42-45; SC-SfMLearner and "
                    "monodepth2 use nearest) and named ModuleLists upconvs0/upconvs1/dispconvs; "
                    "returns DEPTH = 1/(10*sigmoid(x)+0.01) (DepthNet.py:112-115)",
                    "pose_net": "models.PoseNet() (18 layers, 2 images) PoseDecoder conv_squeeze + convs_pose.0-2, "
                    "*0.01, view(-1,6) (models/PoseNet.py)",
                    "rectify_net": "v2 only: models.RectifyNet() = ResnetEncoder(18, 2 images) + RotDecoder "
                    "(convs_pose.2: 256->3, NO 0.01 factor) -> rotation (3); used only in training/"
                    "validation (SC_DepthV2.py:23-69,144), not by inference.py"
                    if version == "v2"
                    else "none (v2 only)",
                    "key_prefixes": [
                        "depth_net.encoder.encoder.",
                        "depth_net.decoder.upconvs0.<cnt>.conv.conv.",
                        "depth_net.decoder.upconvs1.<cnt>.conv.conv.",
                        "depth_net.decoder.dispconvs.<s>.conv.",
                        "pose_net.encoder.encoder.",
                        "pose_net.decoder.conv_squeeze.",
                        "pose_net.decoder.convs_pose.<0..2>.",
                    ]
                    + (
                        [
                            "rectify_net.encoder.encoder.",
                            "rectify_net.decoder.conv_squeeze.",
                            "rectify_net.decoder.convs_pose.<0..2>.",
                        ]
                        if version == "v2"
                        else []
                    ),
                    "index_map": "upconvs0[cnt]/upconvs1[cnt] with cnt=0..4 for decoder level i=4..0; dispconvs[s] "
                    "for scale s=0..3 (DepthNet.py:68-90)",
                    "versions": "v1, v2, v3 use the SAME DepthNet/PoseNet classes (SC_Depth.py:17-18, SC_DepthV2.py:19-21, "
                    "SC_DepthV3.py:18-19); v2 additionally has rectify_net.* keys; v3 differs only in losses",
                },
                "input_size_hw": [H, W],
                "inputs": {
                    "target": f"{tag}.input.png",
                    "source": f"{tag}.source.png",
                    "target_photo": TARGET_REL,
                    "source_photo": SOURCE_REL,
                },
                "preprocessing": {
                    "source": "inference.py:37-44,67-68; datasets/custom_transforms.py:21-48,101-121",
                    "read": "imageio.imread(file).astype(np.float32)",
                    "resize": f"RescaleTo(get_training_size('{hparams.dataset_name}') = [{H}, {W}]) -> "
                    "cv2.resize(im, dsize=(W, H), interpolation=cv2.INTER_LINEAR) on the FLOAT image",
                    "resize_quantisation": "the PNG is round(clip(float cv2 result)); outputs are computed from the PNG. "
                    f"max |float resize - png|: target {qerr['target']:.3f}, source {qerr['source']:.3f} (0..255)",
                    "to_tensor": "ArrayToTensor: HWC->CHW, /255",
                    "normalisation": "Normalize(mean 0.45, std 0.225) per channel, outside the network",
                    "opencv_version": cv2.__version__,
                },
                "depth_mapping": "network output IS depth: depth = 1/(10*sigmoid(logit)+0.01) (DepthNet.py:112-115); "
                "inference.py:78-79 saves pred_depth[0,0] as .npy; disp stored here = 1/depth",
                "pose_convention": {
                    "call": "pose = pose_net(tgt_img, ref_img) [B,6] (tx,ty,tz,rx,ry,rz) (SC_Depth.py:35); "
                    "poses_inv = pose_net(ref_img, tgt_img) (SC_Depth.py:36)",
                    "frame_order": "img1 = target 000001, img2 = source 000002, torch.cat([img1,img2],1) (PoseNet.py:211-213)",
                    "to_matrix": "losses/inverse_warp.py pose_vec2mat(vec, 'euler') -> [R|t] (inverse_warp.py:69-85)",
                    "meaning": "as SC-SfMLearner: target-camera coords -> source-camera coords "
                    "(losses/inverse_warp.py:87-123 inverse_warp with T = pose_vec2mat(pose))",
                },
                "outputs": {
                    "file": f"{name}.outputs.npz",
                    "depth": f"[{H},{W}] depth_net(normalised input png)",
                    "disp": "NOT stored (size): 1/depth; the network computes depth = 1.0/(10*sigmoid+0.01)",
                    "pose_vec": "[6]",
                    "pose_T": "[4,4]",
                    "pose_vec_inv": "[6] pose_net(source,target)",
                    "pose_T_inv": "[4,4]",
                    **(
                        {"rectify_rot": "[3] rectify_net(target, source) (euler angles, training only)"}
                        if version == "v2"
                        else {}
                    ),
                },
                "output_stats": [stats("depth", depth), stats("disp", disp), stats("pose_vec", pose)],
                "hparams": dict(vars(hparams)),
                "notes": [
                    "inference.py:30 loads with system.load_from_checkpoint(ckpt_path, strict=False)",
                    "v2 has no KITTI config in the repo (configs/v2: nyu, bonn, tum); the fixture uses configs/v2/nyu.txt "
                    "and its training size 256x320 on the KITTI photo",
                    "DepthNet/PoseNet default pretrained=True -> resnet_encoder.py uses weights='IMAGENET1K_V1' for one "
                    "image and torch.hub.load_state_dict_from_url(models.resnet.model_urls[...]) for two images "
                    "(model_urls no longer exists in torchvision 0.29); the fixture builds with pretrained=False-equivalent "
                    "modules whose keys are identical",
                ],
            }
            write_json(os.path.join(out, f"{name}.layout.json"), layout)
            made += [f"{name}.layout.json", f"{name}.outputs.npz"]
            print(name, layout["output_stats"])
    return made


# --------------------------------------------------------------- torchvision
def make_torchvision(md2_root: str, out: str) -> list[str]:
    import torchvision
    from torchvision import models as tvm

    made = []
    H, W = 64, 128
    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    u8s = {}
    for role, fn in (("target", "000001.png"), ("source", "000002.png")):
        im = Image.open(os.path.join(KITTI, fn)).convert("RGB").resize((W, H), Image.BILINEAR)
        u8s[role] = np.asarray(im, dtype=np.uint8)
    save_png(os.path.join(out, "torchvision_64x128.input.png"), u8s["target"])
    save_png(os.path.join(out, "torchvision_64x128.source.png"), u8s["source"])
    made += ["torchvision_64x128.input.png", "torchvision_64x128.source.png"]

    def t01(role):
        a = load_png_uint8(
            os.path.join(out, f"torchvision_64x128.{'input' if role == 'target' else 'source'}.png")
        )
        return torch.from_numpy(a.astype(np.float32) / 255.0).permute(2, 0, 1).unsqueeze(0)

    x = (t01("target") - mean) / std

    def five(net, x):
        f0 = net.relu(net.bn1(net.conv1(x)))
        f1 = net.layer1(net.maxpool(f0))
        f2 = net.layer2(f1)
        f3 = net.layer3(f2)
        f4 = net.layer4(f3)
        return [f0, f1, f2, f3, f4]

    seeded = {}
    for layers in (18, 50):
        name = f"torchvision_resnet{layers}"
        seed = SEEDS[name]
        net = getattr(tvm, f"resnet{layers}")(weights=None)
        sd = net.state_dict()
        lay = sw.layout_from_state_dict(sd)
        damp_residuals(lay)
        load_seeded(net, lay, seed)
        seeded[layers] = sw.seeded_state_dict(lay, seed)
        net.eval()
        with torch.no_grad():
            feats = five(net, x)
            logits = net(x)
        np.savez_compressed(
            os.path.join(out, f"{name}.outputs.npz"),
            **{f"feat{i}": f[0].numpy().astype(np.float32) for i, f in enumerate(feats)},
            logits_first10=logits[0, :10].numpy().astype(np.float32),
        )
        layout = {
            "model": name,
            "peer": {
                "repo": "pytorch/vision",
                "version": torchvision.__version__,
                "file_name_convention": {18: "resnet18-f37072fd.pth", 50: "resnet50-0676ba61.pth"}[layers],
            },
            "seed": seed,
            "files": [
                {
                    "file": {18: "resnet18-f37072fd.pth", 50: "resnet50-0676ba61.pth"}[layers],
                    "part": "resnet",
                    "object": "@state_dict:resnet",
                    "metadata": {"resnet": metadata_of(sd)},
                    "source": "torchvision model zoo files are plain state dicts of torchvision.models.resnetN() "
                    "(fc.weight/fc.bias included); IMAGENET1K_V1 urls in torchvision/models/resnet.py",
                }
            ],
            "state_dict_layouts": {"resnet": lay},
            "architecture": "torchvision.models.resnet%d(weights=None): conv1 7x7/2 (no bias), bn1, relu, maxpool 3x3/2 pad 1, "
            "layer1-4%s, avgpool, fc 1000"
            % (
                layers,
                ", Bottleneck with stride on the 3x3 conv2 (v1.5), downsample = conv1x1+BN as downsample.0/.1"
                if layers == 50
                else ", BasicBlock, downsample.0/.1 in layer2-4 block 0",
            ),
            "input_size_hw": [H, W],
            "inputs": {"target": "torchvision_64x128.input.png", "target_photo": TARGET_REL},
            "preprocessing": "PIL resize of the photo to 128x64 (BILINEAR) -> uint8 PNG; /255; "
            "(x - [0.485,0.456,0.406]) / [0.229,0.224,0.225] (ImageNet)",
            "outputs": {
                "file": f"{name}.outputs.npz",
                "feat0": "relu(bn1(conv1(x)))",
                "feat1": "layer1(maxpool(feat0))",
                "feat2": "layer2",
                "feat3": "layer3",
                "feat4": "layer4",
                "logits_first10": "net(x)[0, :10] (avgpool+fc path; first 10 classes only, to stay small)",
                "note": "the five maps monodepth2/SC ResnetEncoder.forward returns (resnet_encoder.py:87-98)",
            },
            "output_stats": [stats(f"feat{i}", f) for i, f in enumerate(feats)],
        }
        write_json(os.path.join(out, f"{name}.layout.json"), layout)
        made += [f"{name}.layout.json", f"{name}.outputs.npz"]
        print(name, layout["output_stats"])

    # monodepth2's pretrained 2-image pose encoder path (networks/resnet_encoder.py:42-59)
    commit = git_commit(md2_root)
    name = "monodepth2_pose_encoder_from_torchvision18"
    import torch.utils.model_zoo as model_zoo

    urls_before = getattr(tvm.resnet, "model_urls", None)
    load_before = model_zoo.load_url
    with peer_import(md2_root, ("networks", "layers", "utils", "kitti_utils")):
        import networks

        fake_urls = {f"resnet{n}": f"seeded://torchvision_resnet{n}" for n in (18, 34, 50, 101, 152)}
        tvm.resnet.model_urls = fake_urls

        def fake_load_url(url, *a, **k):
            n = int(url.rsplit("resnet", 1)[1])
            return OrderedDict((kk, vv.clone()) for kk, vv in seeded[n].items())

        model_zoo.load_url = fake_load_url
        try:
            enc = networks.ResnetEncoder(18, True, num_input_images=2)
        finally:
            model_zoo.load_url = load_before
            if urls_before is None:
                del tvm.resnet.model_urls
            else:
                tvm.resnet.model_urls = urls_before
        enc.eval()
        with torch.no_grad():
            pair = torch.cat([t01("target"), t01("source")], 1)  # [0,1]; encoder normalises (x-0.45)/0.225
            feats = enc(pair)
        np.savez_compressed(
            os.path.join(out, f"{name}.outputs.npz"),
            **{f"feat{i}": f[0].numpy().astype(np.float32) for i, f in enumerate(feats)},
            conv1_weight_sum=enc.encoder.conv1.weight.detach().sum((2, 3)).numpy().astype(np.float32),
        )
        layout = {
            "model": name,
            "peer": {"repo": "nianticlabs/monodepth2", "commit": commit},
            "seed": SEEDS["torchvision_resnet18"],
            "weights_from": "torchvision_resnet18.layout.json (same seed): the seeded torchvision resnet18 state dict",
            "files": [],
            "state_dict_layouts": {},
            "loading_path": "networks.ResnetEncoder(18, pretrained=True, num_input_images=2) -> "
            "resnet_multiimage_input (networks/resnet_encoder.py:42-59): "
            "loaded = model_zoo.load_url(models.resnet.model_urls['resnet18']); "
            "loaded['conv1.weight'] = torch.cat([loaded['conv1.weight']] * 2, 1) / 2; "
            "model.load_state_dict(loaded) (strict, fc.* included). Reproduced by setting "
            "torchvision.models.resnet.model_urls (gone in torchvision 0.29) to placeholder urls "
            "and monkeypatching torch.utils.model_zoo.load_url to return the seeded dict; "
            "SC-SfMLearner's models/resnet_encoder.py:54-58 is the same code; sc_depth_pl's uses "
            "torch.hub.load_state_dict_from_url (same dict).",
            "input_size_hw": [H, W],
            "inputs": {"target": "torchvision_64x128.input.png", "source": "torchvision_64x128.source.png"},
            "preprocessing": "ToTensor-like /255 of both PNGs, torch.cat([target, source], 1) (6 channels); "
            "monodepth2's ResnetEncoder.forward normalises inside: (x-0.45)/0.225 (NOT ImageNet mean/std)",
            "outputs": {
                "file": f"{name}.outputs.npz",
                "feat0..feat4": "ResnetEncoder.forward features",
                "conv1_weight_sum": "[64,6] widened conv1 weight summed over the 7x7 kernel (repeat x2 along dim 1, /2)",
            },
            "output_stats": [stats(f"feat{i}", f) for i, f in enumerate(feats)],
        }
        write_json(os.path.join(out, f"{name}.layout.json"), layout)
        made += [f"{name}.layout.json", f"{name}.outputs.npz"]
        print(name, layout["output_stats"])
    return made


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sc-sfmlearner", required=True)
    ap.add_argument("--monodepth2", required=True)
    ap.add_argument("--sc-depth", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args()
    os.makedirs(args.out, exist_ok=True)
    torch.set_num_threads(max(1, min(4, os.cpu_count() or 1)))
    import warnings

    warnings.filterwarnings("ignore", category=UserWarning)
    made = []
    made += make_sc_sfmlearner(os.path.abspath(args.sc_sfmlearner), args.out)
    made += make_monodepth2(os.path.abspath(args.monodepth2), args.out)
    made += make_sc_depth(os.path.abspath(args.sc_depth), args.out)
    made += make_torchvision(os.path.abspath(args.monodepth2), args.out)
    env = {
        "torch": torch.__version__,
        "numpy": np.__version__,
        "python": sys.version.split()[0],
        "pillow": __import__("PIL").__version__,
    }
    for mod in ("torchvision", "cv2", "skimage", "scipy", "imageio"):
        try:
            env[mod] = importlib.import_module(mod).__version__
        except Exception:
            pass
    write_json(
        os.path.join(args.out, "MANIFEST.json"),
        {
            "files": sorted(set(made)),
            "environment": env,
            "peers": {
                "SC-SfMLearner-Release": git_commit(args.sc_sfmlearner),
                "monodepth2": git_commit(args.monodepth2),
                "sc_depth_pl": git_commit(args.sc_depth),
            },
        },
    )
    total = sum(os.path.getsize(os.path.join(args.out, f)) for f in set(made))
    print(f"wrote {len(set(made))} files, {total / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
