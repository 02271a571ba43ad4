#!/usr/bin/env python
"""Self-check of the peer fixtures: rebuild every peer FILE from its layout JSON with
tests/fixtures/peers/seeded_weights.py's writer, torch.load it (weights_only=True;
the Lightning .ckpt needs argparse.Namespace allow-listed), load it into the PEER'S
OWN model the way the peer's inference/eval script does, re-run the forward from
the stored input PNGs and compare with <model>.outputs.npz.

    /work/peer_venv/bin/python tools/peer_fixtures/check_fixtures.py \
        --sc-sfmlearner /work/peers/SC-SfMLearner-Release --monodepth2 /work/peers/monodepth2 \
        --sc-depth /work/peers/sc_depth_pl --fixtures tests/fixtures/peers
"""

from __future__ import annotations

import argparse
import json
import os
import pickle
import sys
import tempfile
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from PIL import Image

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "..", "tests", "fixtures", "peers"))  # seeded_weights.py
import seeded_weights as sw  # noqa: E402
from make_peer_fixtures import load_png_uint8, peer_import  # noqa: E402

FAIL = []


def check(name: str, got, want, atol=1e-5, rtol=1e-5):
    got = np.asarray(got, dtype=np.float32)
    want = np.asarray(want, dtype=np.float32)
    ok = got.shape == want.shape and np.allclose(got, want, atol=atol, rtol=rtol)
    err = float(np.abs(got - want).max()) if got.shape == want.shape else float("inf")
    print(f"  {'ok  ' if ok else 'FAIL'} {name}: shape {got.shape} max|diff| {err:.3g}")
    if not ok:
        FAIL.append(name)


def load_layout(fx, model):
    with open(os.path.join(fx, f"{model}.layout.json")) as f:
        return json.load(f)


def write_and_load(layout, tmp):
    paths = sw.write_peer_files(layout, tmp)
    loaded = {}
    for fd, p in zip(layout["files"], paths):
        try:
            obj = torch.load(p, map_location="cpu", weights_only=True)
            how = "weights_only=True"
        except pickle.UnpicklingError:
            with torch.serialization.safe_globals([argparse.Namespace]):
                obj = torch.load(p, map_location="cpu", weights_only=True)
            how = (
                "weights_only=True + safe_globals([argparse.Namespace]) (plain weights_only=True refused it)"
            )
        print(f"  loaded {fd['file']} ({os.path.getsize(p) / 1e6:.1f} MB) with {how}")
        loaded[fd["file"]] = obj
    return loaded


def sc_tensor(u8):
    img = np.transpose(u8.astype(np.float32), (2, 0, 1))
    return (torch.from_numpy(img).unsqueeze(0) / 255 - 0.45) / 0.225


def check_sc_sfmlearner(root, fx, tmp):
    with peer_import(root, ("models", "inverse_warp")):
        import models
        from inverse_warp import pose_vec2mat

        for layers in (18, 50):
            name = f"sc_sfmlearner_resnet{layers}"
            print(name)
            lay = load_layout(fx, name)
            files = write_and_load(lay, os.path.join(tmp, name))
            w = files["dispnet_model_best.pth.tar"]
            assert set(w) == {"epoch", "state_dict"}
            disp_net = models.DispResNet(layers, False)
            disp_net.load_state_dict(w["state_dict"])  # run_inference.py:41-42 (strict)
            disp_net.eval()
            pw = files["exp_pose_model_best.pth.tar"]
            pose_net = models.PoseResNet(18, False)
            pose_net.load_state_dict(pw["state_dict"], strict=True)  # test_pose.py:38 uses strict=False
            pose_net.eval()
            assert hasattr(w["state_dict"], "_metadata"), "state dict _metadata lost"
            tgt = sc_tensor(load_png_uint8(os.path.join(fx, lay["inputs"]["target"])))
            src = sc_tensor(load_png_uint8(os.path.join(fx, lay["inputs"]["source"])))
            ref = np.load(os.path.join(fx, f"{name}.outputs.npz"))
            with torch.no_grad():
                disp = disp_net(tgt)
                pose = pose_net(tgt, src)
                pose_inv = pose_net(src, tgt)
            check(f"{name} disp", disp[0, 0], ref["disp"])
            check(f"{name} pose_vec", pose[0], ref["pose_vec"], atol=1e-6)
            check(f"{name} pose_T", pose_vec2mat(pose)[0], ref["pose_T"][:3], atol=1e-6)
            check(f"{name} pose_vec_inv", pose_inv[0], ref["pose_vec_inv"], atol=1e-6)


def check_monodepth2(root, fx, tmp):
    from torchvision import transforms

    name = "monodepth2_mono_640x192"
    print(name)
    with peer_import(root, ("networks", "layers", "utils", "kitti_utils")):
        import networks
        from layers import disp_to_depth, transformation_from_parameters

        lay = load_layout(fx, name)
        files = write_and_load(lay, os.path.join(tmp, name))
        enc_d = files["encoder.pth"]
        encoder = networks.ResnetEncoder(18, False)
        assert (enc_d["height"], enc_d["width"], enc_d["use_stereo"]) == (192, 640, False)
        encoder.load_state_dict(
            {k: v for k, v in enc_d.items() if k in encoder.state_dict()}
        )  # test_simple.py:87-88
        depth_decoder = networks.DepthDecoder(num_ch_enc=encoder.num_ch_enc, scales=range(4))
        depth_decoder.load_state_dict(files["depth.pth"])
        pose_encoder = networks.ResnetEncoder(18, False, 2)
        pose_encoder.load_state_dict(files["pose_encoder.pth"])  # evaluate_pose.py:72-73
        pose_decoder = networks.PoseDecoder(pose_encoder.num_ch_enc, 1, 2)
        pose_decoder.load_state_dict(files["pose.pth"])  # evaluate_pose.py:75-76
        for m in (encoder, depth_decoder, pose_encoder, pose_decoder):
            m.eval()
        tt = transforms.ToTensor()
        tgt = tt(Image.fromarray(load_png_uint8(os.path.join(fx, lay["inputs"]["target"])))).unsqueeze(0)
        src = tt(Image.fromarray(load_png_uint8(os.path.join(fx, lay["inputs"]["source"])))).unsqueeze(0)
        ref = np.load(os.path.join(fx, f"{name}.outputs.npz"))
        oh, ow = [int(v) for v in ref["full_size_hw"]]
        with torch.no_grad():
            disp = depth_decoder(encoder(tgt))[("disp", 0)]
            full = F.interpolate(disp, (oh, ow), mode="bilinear", align_corners=False)
            _, depth_full = disp_to_depth(full, 0.1, 100)
            aa, tr = pose_decoder([pose_encoder(torch.cat([tgt, src], 1))])
            T = transformation_from_parameters(aa[:, 0], tr[:, 0])
            aa_b, tr_b = pose_decoder([pose_encoder(torch.cat([src, tgt], 1))])
            Tb = transformation_from_parameters(aa_b[:, 0], tr_b[:, 0], invert=True)
        check(f"{name} disp", disp[0, 0], ref["disp"])
        check(f"{name} disp_full_sub4", full[0, 0, ::4, ::4], ref["disp_full_sub4"])
        check(f"{name} depth_full_sub4", depth_full[0, 0, ::4, ::4], ref["depth_full_sub4"], rtol=1e-4)
        check(f"{name} axisangle", aa[0], ref["axisangle"], atol=1e-6)
        check(f"{name} translation", tr[0], ref["translation"], atol=1e-6)
        check(f"{name} pose_T", T[0], ref["pose_T"], atol=1e-6)
        check(f"{name} pose_T_src_first_inverted", Tb[0], ref["pose_T_src_first_inverted"], atol=1e-6)


def check_sc_depth(root, fx, tmp):
    with peer_import(root, ("models", "losses", "config", "datasets")):
        import datasets.custom_transforms as ct
        from losses.inverse_warp import pose_vec2mat
        from models.DepthNet import DepthNet
        from models.PoseNet import PoseNet
        from models.RectifyNet import RectifyNet

        tf = ct.Compose([ct.ArrayToTensor(), ct.Normalize()])
        for name in ("sc_depth_v1_kitti", "sc_depth_v2_nyu", "sc_depth_v3_kitti"):
            print(name)
            lay = load_layout(fx, name)
            files = write_and_load(lay, os.path.join(tmp, name))
            ck = files[lay["files"][0]["file"]]
            print(
                "  ckpt keys:",
                list(ck),
                "| hyper_parameters['hparams'] is",
                type(ck["hyper_parameters"]["hparams"]).__module__
                + "."
                + type(ck["hyper_parameters"]["hparams"]).__name__,
            )
            hp = ck["hyper_parameters"]["hparams"]
            assert hp.model_version == lay["peer"]["model_version"]
            system = torch.nn.Module()
            system.depth_net = DepthNet(hp.resnet_layers, pretrained=False)
            system.pose_net = PoseNet(pretrained=False)
            if hp.model_version == "v2":
                system.rectify_net = RectifyNet(pretrained=False)
            system.load_state_dict(
                ck["state_dict"], strict=True
            )  # Lightning loads state_dict into the module
            system.eval()
            ts = []
            for role in ("target", "source"):
                a = load_png_uint8(os.path.join(fx, lay["inputs"][role])).astype(np.float32)
                ts.append(tf([a])[0][0].unsqueeze(0))
            ref = np.load(os.path.join(fx, f"{name}.outputs.npz"))
            with torch.no_grad():
                depth = system.depth_net(ts[0])
                pose = system.pose_net(ts[0], ts[1])
            check(f"{name} depth", depth[0, 0], ref["depth"], rtol=1e-4)
            check(f"{name} pose_vec", pose[0], ref["pose_vec"], atol=1e-6)
            check(f"{name} pose_T", pose_vec2mat(pose)[0], ref["pose_T"][:3], atol=1e-6)
            if "rectify_rot" in ref:
                with torch.no_grad():
                    rot = system.rectify_net(ts[0], ts[1])
                check(f"{name} rectify_rot", rot[0], ref["rectify_rot"], atol=1e-6)


def check_torchvision(fx, tmp):
    from torchvision import models as tvm

    mean = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
    std = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
    for layers in (18, 50):
        name = f"torchvision_resnet{layers}"
        print(name)
        lay = load_layout(fx, name)
        files = write_and_load(lay, os.path.join(tmp, name))
        net = getattr(tvm, f"resnet{layers}")(weights=None)
        net.load_state_dict(files[lay["files"][0]["file"]])
        net.eval()
        a = load_png_uint8(os.path.join(fx, lay["inputs"]["target"]))
        x = (torch.from_numpy(a.astype(np.float32) / 255.0).permute(2, 0, 1).unsqueeze(0) - mean) / std
        ref = np.load(os.path.join(fx, f"{name}.outputs.npz"))
        with torch.no_grad():
            f = net.relu(net.bn1(net.conv1(x)))
            feats = [f]
            f = net.layer1(net.maxpool(f))
            feats.append(f)
            for l in (net.layer2, net.layer3, net.layer4):
                f = l(f)
                feats.append(f)
            logits = net(x)
        for i, ft in enumerate(feats):
            check(f"{name} feat{i}", ft[0], ref[f"feat{i}"], rtol=1e-4)
        check(f"{name} logits_first10", logits[0, :10], ref["logits_first10"], rtol=1e-4, atol=1e-4)


def check_md2_pose_encoder_from_torchvision(root, fx):
    name = "monodepth2_pose_encoder_from_torchvision18"
    print(name)
    tv = load_layout(fx, "torchvision_resnet18")
    loaded = sw.seeded_state_dict(tv["state_dict_layouts"]["resnet"], tv["seed"])
    # what resnet_multiimage_input does with model_zoo's dict (networks/resnet_encoder.py:55-58)
    loaded["conv1.weight"] = torch.cat([loaded["conv1.weight"]] * 2, 1) / 2
    with peer_import(root, ("networks", "layers", "utils", "kitti_utils")):
        import networks

        enc = networks.ResnetEncoder(18, False, num_input_images=2)
        enc.encoder.load_state_dict(loaded)
        enc.eval()
        lay = load_layout(fx, name)
        ts = [
            torch.from_numpy(load_png_uint8(os.path.join(fx, lay["inputs"][r])).astype(np.float32) / 255.0)
            .permute(2, 0, 1)
            .unsqueeze(0)
            for r in ("target", "source")
        ]
        ref = np.load(os.path.join(fx, f"{name}.outputs.npz"))
        with torch.no_grad():
            feats = enc(torch.cat(ts, 1))
        for i, ft in enumerate(feats):
            check(f"{name} feat{i}", ft[0], ref[f"feat{i}"], rtol=1e-4)
        check(
            f"{name} conv1_weight_sum", enc.encoder.conv1.weight.detach().sum((2, 3)), ref["conv1_weight_sum"]
        )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sc-sfmlearner", required=True)
    ap.add_argument("--monodepth2", required=True)
    ap.add_argument("--sc-depth", required=True)
    ap.add_argument("--fixtures", required=True)
    args = ap.parse_args()
    warnings.filterwarnings("ignore", category=UserWarning)
    with tempfile.TemporaryDirectory() as tmp:
        check_sc_sfmlearner(os.path.abspath(args.sc_sfmlearner), args.fixtures, tmp)
        check_monodepth2(os.path.abspath(args.monodepth2), args.fixtures, tmp)
        check_sc_depth(os.path.abspath(args.sc_depth), args.fixtures, tmp)
        check_torchvision(args.fixtures, tmp)
        check_md2_pose_encoder_from_torchvision(os.path.abspath(args.monodepth2), args.fixtures)
    print("FAILED: " + ", ".join(FAIL) if FAIL else "all fixture checks passed")
    sys.exit(1 if FAIL else 0)


if __name__ == "__main__":
    main()
