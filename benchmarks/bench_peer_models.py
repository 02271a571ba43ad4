"""A converted peer model's depth speed in mgdepth beside the peer's own code, at the peer's input size.

For each peer model (SC-SfMLearner ResNet-18 / ResNet-50 at 832x256, monodepth2 mono at 640x192,
SC-Depth at 832x256): the peer files are rebuilt in the peer's layout from the fixtures
(tests/fixtures/peers), converted with mgdepth.peers, and timed as mgdepth runs them
(``mgdepth.api``'s path: BatchNorm folded, channels-last, finest disparity only, inference_mode). With
``--peers-root`` (a folder holding the peers' checkouts: SC-SfMLearner-Release/, monodepth2/,
sc_depth_pl/) the peer's own model code is timed too, as its inference script runs it (eval, no_grad);
that needs the peers' dependencies (torchvision), so run it in their environment with mgdepth on the
path: ``PYTHONPATH=src /work/peer_venv/bin/python benchmarks/bench_peer_models.py --peers-root /work/peers``.

Beside every timing: the fp32 GEMM GFLOP/s measured just before, and the peak RSS. Never asserts on time.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

from mgdepth.networks.fuse import finest_only, prepare_for_inference
from mgdepth.peers import monodepth2, sc_depth, sc_sfmlearner
from mgdepth.perf import gemm_gflops, peak_rss_mib

ROOT = Path(__file__).resolve().parents[1]
FIXTURES = ROOT / "tests" / "fixtures" / "peers"
sys.path.insert(0, str(FIXTURES))
from seeded_weights import write_peer_files  # noqa: E402

MODELS = ("sc_sfmlearner_resnet18", "sc_sfmlearner_resnet50", "monodepth2_mono_640x192", "sc_depth_v1_kitti")


def _converted(model: str, folder: Path):
    files = write_peer_files(json.loads((FIXTURES / f"{model}.layout.json").read_text()), str(folder))
    if model.startswith("sc_sfmlearner"):
        return sc_sfmlearner.convert(folder / "dispnet_model_best.pth.tar"), files
    if model.startswith("monodepth2"):
        return monodepth2.convert(folder), files
    return sc_depth.convert(files[0]), files


def _peer_net(model: str, peers_root: Path, files: list[str]):
    """The peer's own DepthNet from its code, loaded as its inference script does."""
    if model.startswith("sc_sfmlearner"):
        sys.path.insert(0, str(peers_root / "SC-SfMLearner-Release"))
        from models import DispResNet  # the peer's module

        net = DispResNet(50 if "50" in model else 18, False)
        net.load_state_dict(torch.load(files[0], weights_only=True)["state_dict"])
        sys.path.pop(0)
        return net.eval()
    if model.startswith("monodepth2"):
        sys.path.insert(0, str(peers_root / "monodepth2"))
        import networks  # the peer's package

        encoder = networks.ResnetEncoder(18, False)
        enc = torch.load(Path(files[0]).parent / "encoder.pth", weights_only=True)
        encoder.load_state_dict({k: v for k, v in enc.items() if k in encoder.state_dict()})
        decoder = networks.DepthDecoder(encoder.num_ch_enc, scales=range(4))
        decoder.load_state_dict(torch.load(Path(files[0]).parent / "depth.pth", weights_only=True))
        sys.path.pop(0)
        return torch.nn.Sequential(encoder, decoder).eval()
    raise SystemExit("the SC-Depth peer timing needs its Lightning system; not timed here")


def _time(fn, x: torch.Tensor, repeats: int) -> float:
    fn(x)  # warm-up
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn(x)
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models", default=",".join(MODELS))
    parser.add_argument("--batch", type=int, default=1)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--peers-root", type=Path, default=None)
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args(argv)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} threads, batch {args.batch}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for model in args.models.split(","):
            converted, files = _converted(model, Path(tmp) / model)
            h, w = converted.config.height, converted.config.width
            x = torch.rand(args.batch, 3, h, w)
            fused = finest_only(prepare_for_inference(converted.nets.depth, channels_last=True)).eval()

            def mgdepth_run(t, net=fused):
                with torch.inference_mode():
                    net(t.contiguous(memory_format=torch.channels_last))

            paths = {"mgdepth": mgdepth_run}
            if args.peers_root is not None and not model.startswith("sc_depth"):
                peer = _peer_net(model, args.peers_root, files)

                def peer_run(t, net=peer):
                    with torch.no_grad():
                        net(t)

                paths["peer"] = peer_run
            for name, fn in paths.items():
                gemm = gemm_gflops()
                seconds = _time(fn, x, args.repeats)
                row = {"model": model, "path": name, "size": f"{w}x{h}", "batch": args.batch,
                       "img_per_s": args.batch / seconds, "gemm_gflops": gemm, "peak_rss_mib": peak_rss_mib()}
                rows.append(row)
                print(f"{model:26s} {name:8s} {w}x{h}  {row['img_per_s']:6.2f} img/s  "
                      f"(GEMM {gemm:.0f} GFLOP/s, peak RSS {row['peak_rss_mib']:.0f} MiB)")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
