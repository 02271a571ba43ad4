"""`mgdepth eval-depth`: single-image depth metrics on KITTI (Eigen split), Make3D Test134 or any
prepared-format folder with depth/*.npy, from a checkpoint or from saved predictions.

Saved predictions (``--save-predictions`` / ``--predictions``) are an ``.npz`` without pickles:
``depth`` float32 (N,H,W), ``names`` str (N,), and ``hw`` int32 (N,2), each prediction's own size:
predictions of different sizes are stored top-left in the (N, max H, max W) array, zero-padded.
``--predictions`` also reads a bare ``.npy`` of N maps in the test set's order, with
``--predictions-hold disparity`` (monodepth2's ``--ext_disp_to_eval`` / ``--save_pred_disps`` file) or
``depth`` (SC-SfMLearner's ``test_disp.py`` ``predictions.npy``).
"""

from __future__ import annotations

import argparse
import itertools
import struct
import zipfile
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mgdepth.errors import MgdepthError

NAME = "eval-depth"
RESIZE_MODES = ("disparity", "depth", "sc-sfmlearner")
HELP = "evaluate single-image depth (KITTI Eigen, Make3D, prepared folders) from a checkpoint or predictions"
OUTPUTS = ("json", "save_predictions")  # checked against the inputs (mgdepth.cli)
ROOT_INPUTS = ("data",)  # outputs may sit at its top level, never in its scene/drive folders


def add_arguments(parser: argparse.ArgumentParser) -> None:
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--checkpoint", type=Path, help="model checkpoint to predict with (mgdepth.api.load_model)"
    )
    src.add_argument(
        "--predictions",
        type=Path,
        metavar="FILE",
        help="saved predictions to evaluate instead: mgdepth's .npz (--save-predictions), or an .npy of N "
        "maps in the test set's order (monodepth2's disparities, SC-SfMLearner's predictions.npy) with "
        "--predictions-hold",
    )
    parser.add_argument(
        "--predictions-hold",
        choices=("disparity", "depth"),
        default=None,
        help="what an .npy --predictions file holds: disparity (monodepth2's --ext_disp_to_eval / "
        "disps_eigen_split.npy) or depth (SC-SfMLearner's predictions.npy); required for .npy",
    )
    parser.add_argument(
        "--data",
        required=True,
        type=Path,
        help="kitti: KITTI raw root; make3d: folder with Test134; generic: a prepared-format folder",
    )
    parser.add_argument(
        "--split",
        type=Path,
        default=None,
        help="kitti: test list ('<date>/<drive> <frame> l' a line, e.g. the Eigen test_files.txt); "
        "generic: scene list (default DATA/test.txt, else DATA/val.txt)",
    )
    parser.add_argument(
        "--gt-depth",
        type=Path,
        default=None,
        metavar="FILE.npz",
        help="kitti: ground truth in split order (default: projected from the velodyne scans)",
    )
    parser.add_argument(
        "--velodyne-depth",
        choices=("lidar-x", "camera-z"),
        default="lidar-x",
        help="kitti without --gt-depth: what the projected ground truth stores, the velodyne forward "
        "coordinate (default, as monodepth2's export_gt_depth.py) or the camera z",
    )
    parser.add_argument(
        "--allow-pickle",
        action="store_true",
        help="kitti: accept a --gt-depth file that needs unpickling (monodepth2's export_gt_depth.py "
        "gt_depths.npz); unpickling can run code from the file, so only for files you trust",
    )
    parser.add_argument("--protocol", choices=("kitti", "make3d", "generic"), default="kitti")
    parser.add_argument(
        "--crop", choices=("garg", "eigen", "none"), default="garg", help="kitti crop (default garg)"
    )
    parser.add_argument(
        "--no-median-scaling", action="store_true", help="evaluate metric-scale predictions as is"
    )
    parser.add_argument(
        "--resize",
        choices=RESIZE_MODES,
        default="disparity",
        help="kitti/generic: how a prediction is resized (bilinear) to the ground-truth size: as "
        "disparity, 1/depth (default; monodepth2's evaluate_depth.py), as depth (SfMLearner), or "
        "sc-sfmlearner (disparity with the 1e-6 that SC-SfMLearner's eval_depth.py adds before each "
        "inversion)",
    )
    parser.add_argument(
        "--scaling",
        choices=("median", "camera-height", "none"),
        default=None,
        help="median: per-image median(gt)/median(pred) (default); camera-height: the scale the road "
        "plane of each prediction gives for --camera-height (kitti, generic; reports its error against "
        "the median ratio); none: as is (= --no-median-scaling)",
    )
    parser.add_argument(
        "--camera-height", type=float, default=1.65, metavar="METRES",
        help="with --scaling camera-height: the camera's height above the road (default 1.65, KITTI's)",
    )
    parser.add_argument(
        "--scale-per", choices=("sequence", "frame"), default="sequence",
        help="with --scaling camera-height: a running scale per scene/drive, as predict-depth writes it "
        "(default), or each frame's own",
    )
    from mgdepth.metric_scale import DEFAULT_MAX_TILT_DEG

    parser.add_argument(
        "--max-tilt", type=float, default=DEFAULT_MAX_TILT_DEG, metavar="DEG",
        help="with --scaling camera-height: the road plane's largest tilt "
        f"(default {DEFAULT_MAX_TILT_DEG:g})",
    )
    parser.add_argument(
        "--min-depth", type=float, default=1e-3, help="lower depth bound in metres (default 1e-3)"
    )
    parser.add_argument(
        "--max-depth", type=float, default=None, help="depth cap in metres (default 80; 70 for make3d)"
    )
    parser.add_argument(
        "--json", type=Path, default=None, metavar="OUT.json", help="write the figures as JSON"
    )
    parser.add_argument("--save-predictions", type=Path, default=None, metavar="OUT.npz")
    parser.add_argument("--batch-size", type=int, default=8)
    parser.add_argument("--device", default="auto", help="auto, cpu, cuda, cuda:N")


# --------------------------------------------------------------------------- samples


@dataclass
class DepthSample:
    """One test image: its name (matches saved predictions), lazy gt and lazy image loaders."""

    name: str
    load_gt: Callable[[], np.ndarray]
    load_image: Callable[[], np.ndarray]
    load_classes: Callable[[], np.ndarray] | None = None  # class map at the gt size (built-in world)
    # (K, the image size it is for), for --scaling camera-height
    load_intrinsics: Callable[[], tuple[np.ndarray, tuple[int, int]]] | None = None


def kitti_name(folder: str, frame: int, side: str) -> str:
    """The name of a KITTI test frame: its monodepth2 split line, frame zero-padded to 10 digits."""
    return f"{folder} {frame:010d} {side}"


def kitti_samples(
    root: Path,
    split: Path,
    gt_depth: Path | None,
    allow_pickle: bool = False,
    velodyne_depth: str = "lidar-x",
) -> list[DepthSample]:
    """Frames of a KITTI split list (mgdepth.data.kitti.read_split_list formats); gt from the npz
    (split order) or projected from each frame's velodyne scan."""
    from mgdepth.data import kitti
    from mgdepth.io import read_image, resolve_under

    entries = kitti.read_split_list(split, root)
    if gt_depth is not None:
        gts = kitti.load_gt_depths_npz(gt_depth, allow_pickle=allow_pickle)
        if len(gts) != len(entries):
            raise MgdepthError(
                f"{gt_depth} holds {len(gts)} ground-truth maps but {split} lists {len(entries)} frames; "
                "use the gt file made for this split."
            )

    def gt_loader(i: int, e) -> Callable[[], np.ndarray]:
        if gt_depth is not None:
            return lambda: gts[i]

        def project() -> np.ndarray:
            velo = kitti.velodyne_path(root, e)
            if not velo.is_file():
                raise MgdepthError(
                    f"velodyne scan {velo} is missing; download the drive's velodyne_points "
                    "or pass --gt-depth."
                )
            calib_dir = resolve_under(root, e.folder.split("/")[0])
            cam = kitti.side_to_cam(e.side)
            return kitti.generate_depth_map(calib_dir, velo, cam=cam, value=velodyne_depth)

        return project

    def image_loader(e) -> Callable[[], np.ndarray]:
        path = f"{e.folder}/image_0{kitti.side_to_cam(e.side)}/data/{e.frame:010d}.png"
        return lambda: read_image(resolve_under(root, path))

    def intrinsics_loader(e) -> Callable[[], tuple[np.ndarray, tuple[int, int]]]:
        from mgdepth.data.calib import raw_camera_intrinsics

        date = e.folder.split("/")[0]
        return lambda: raw_camera_intrinsics(resolve_under(root, date), kitti.side_to_cam(e.side))

    return [
        DepthSample(
            kitti_name(e.folder, e.frame, e.side), gt_loader(i, e), image_loader(e),
            load_intrinsics=intrinsics_loader(e),
        )
        for i, e in enumerate(entries)
    ]


def make3d_samples(root: Path) -> list[DepthSample]:
    """Test134 in name order, with mgdepth.data.make3d's pairing and readers (the pieces of its
    load_make3d_test134), but lazy: a full-size image is decoded only to predict it. The image is
    centre-cropped to 2:1 for prediction; the gt is kept whole (the protocol crops it)."""
    from mgdepth.data.make3d import make3d_pairs, read_make3d_depth
    from mgdepth.evaluation.depth import make3d_crop_image
    from mgdepth.io import read_image

    return [
        DepthSample(
            name,
            (lambda mat=mat: read_make3d_depth(mat)),
            (lambda img=img: make3d_crop_image(read_image(img))),
        )
        for name, img, mat in make3d_pairs(root)
    ]


def _generic_scenes(root: Path, split: Path | None) -> list[str]:
    from mgdepth.data.prepared import read_split
    from mgdepth.io import resolve_under
    from mgdepth.safe_paths import read_regular_text

    if split is None:
        name = "test" if (root / "test.txt").is_file() else "val"
        return read_split(root, name)
    if not split.is_file():
        raise MgdepthError(f"scene list {split} does not exist; pass a file of scene names, one a line.")
    try:
        text = read_regular_text(split, "scene list")
    except (OSError, UnicodeDecodeError) as err:
        raise MgdepthError(
            f"cannot read scene list {split} ({err}); pass UTF-8 text, one scene a line."
        ) from None
    scenes = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    scenes = [s for s in scenes if s]
    seen: dict[Path, str] = {}
    for scene in scenes:
        folder = resolve_under(root, scene)
        if not folder.is_dir():
            raise MgdepthError(f"{split} names scene {scene!r}, but it is not a folder in {root}.")
        if folder in seen:  # 'x', './x' and 'x/' are one scene: evaluating it twice would weight it twice
            raise MgdepthError(
                f"{split} lists scene {folder} twice ({seen[folder]!r} and {scene!r}); remove one."
            )
        seen[folder] = scene
    return scenes


def generic_samples(root: Path, split: Path | None) -> list[DepthSample]:
    """Every frame with ``depth/<frame>.npy`` in the prepared-format scenes of ``split`` (default
    ``test.txt``, else ``val.txt``), read with mgdepth.data.prepared."""
    from mgdepth.data.prepared import image_size, load_scene, read_depth
    from mgdepth.io import read_image, resolve_under

    if not root.is_dir():
        raise MgdepthError(f"data folder {root} does not exist; pass a prepared-format folder with --data.")
    from mgdepth.data.classes import read_class_map

    samples = []
    for scene_name in _generic_scenes(root, split):
        scene = load_scene(resolve_under(root, scene_name), scene_name)
        classes = scene.class_paths or [None] * len(scene.frames)
        for frame, depth, cls in zip(scene.frames, scene.depth_paths, classes, strict=True):
            if depth is None:
                continue
            samples.append(
                DepthSample(
                    f"{scene_name}/{frame.stem}",
                    (lambda d=depth, f=frame: read_depth(d, image_size(f))),
                    (lambda f=frame: read_image(f)),
                    load_classes=None
                    if cls is None
                    else (lambda c=cls, f=frame: read_class_map(c, image_size(f))),
                    load_intrinsics=(lambda K=scene.intrinsics, f=frame: (K, image_size(f))),
                )
            )
    if not samples:
        raise MgdepthError(f"no depth/*.npy ground truth in the {root} scenes evaluated")
    return samples


# --------------------------------------------------------------------------- saved predictions


def save_predictions(path: Path, names: Sequence[str], depths: Sequence[np.ndarray]) -> None:
    """Write predictions as a pickle-free npz (see the module docstring), atomically."""
    from mgdepth.io import atomic_path

    if len(names) != len(depths) or not depths:
        raise MgdepthError(f"{len(names)} names for {len(depths)} predictions; nothing saved to {path}")
    hw = np.array([d.shape for d in depths], dtype=np.int32)
    stacked = np.zeros((len(depths), int(hw[:, 0].max()), int(hw[:, 1].max())), dtype=np.float32)
    for i, d in enumerate(depths):
        stacked[i, : d.shape[0], : d.shape[1]] = d
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(f, depth=stacked, names=np.asarray(list(names), dtype=str), hw=hw)


def _npz_member(path: Path, member: str) -> np.ndarray:
    """Array ``member`` of an npz; memory-mapped when stored uncompressed (np.savez), so a large
    prediction file is read one image at a time."""
    from mgdepth.io import check_npz_member

    try:
        with zipfile.ZipFile(path) as zf:
            try:
                info = zf.getinfo(f"{member}.npy")
            except KeyError as err:
                raise MgdepthError(f"{path} has no '{member}' array; keys are {zf.namelist()}") from err
            # The header first: no object, string or absurdly large array, no undecodable member.
            check_npz_member(zf, info, f"predictions file {path} '{member}'", "biufUO")
            if info.compress_type != zipfile.ZIP_STORED:
                with zf.open(info) as f:
                    return np.lib.format.read_array(f, allow_pickle=False)
        with open(path, "rb") as f:
            f.seek(info.header_offset)
            local = f.read(30)
            if local[:4] != b"PK\x03\x04":
                raise MgdepthError(f"{path} is not a valid npz (bad zip header)")
            name_len, extra_len = struct.unpack("<HH", local[26:30])
            f.seek(info.header_offset + 30 + name_len + extra_len)
            version = np.lib.format.read_magic(f)
            reader = (
                np.lib.format.read_array_header_1_0
                if version == (1, 0)
                else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = reader(f)
            offset = f.tell()
    except (zipfile.BadZipFile, ValueError, OSError) as err:
        raise MgdepthError(
            f"predictions file {path} is not a readable npz ({err}); pass a file written by "
            "--save-predictions."
        ) from err
    if dtype.hasobject:
        raise MgdepthError(
            f"{path}: '{member}' holds Python objects; only plain arrays are accepted (no pickle)"
        )
    if int(np.prod(shape)) == 0:
        return np.zeros(shape, dtype=dtype)
    return np.memmap(path, dtype=dtype, mode="r", offset=offset, shape=shape, order="F" if fortran else "C")


class PredictionFile:
    """Read access to a saved-predictions npz: ``names`` and ``depth(i)`` (float32, own size)."""

    def __init__(self, path: Path):
        if not path.is_file():
            raise MgdepthError(
                f"predictions file {path} does not exist; pass a file written by --save-predictions."
            )
        self.path = path
        self.depths = _npz_member(path, "depth")
        if self.depths.ndim == 4 and self.depths.shape[1] == 1:
            self.depths = self.depths[:, 0]
        if self.depths.ndim != 3:
            raise MgdepthError(f"{path}: 'depth' must be (N,H,W), got shape {self.depths.shape}")
        names = _npz_member(path, "names")
        if names.dtype.kind not in ("U", "S") or names.shape != (self.depths.shape[0],):
            raise MgdepthError(
                f"{path}: 'names' must be {self.depths.shape[0]} strings, got {names.dtype} {names.shape}"
            )
        self.names = [str(n) for n in np.asarray(names).astype(str)]
        if len(set(self.names)) != len(self.names):
            raise MgdepthError(f"{path}: 'names' has duplicates; each prediction needs its own name")
        try:
            self.hw = np.asarray(_npz_member(path, "hw"), dtype=np.int64)
        except MgdepthError:
            self.hw = np.tile(self.depths.shape[1:], (len(self.names), 1))
        if self.hw.shape != (len(self.names), 2):
            raise MgdepthError(f"{path}: 'hw' must be ({len(self.names)}, 2), got {self.hw.shape}")

    def __len__(self) -> int:
        return len(self.names)

    def depth(self, i: int) -> np.ndarray:
        h, w = self.hw[i]
        return np.array(self.depths[i, :h, :w], dtype=np.float32)


class ArrayPredictions:
    """A bare ``.npy`` of N maps (N,H,W or N,1,H,W) in the test set's order, without names:
    disparities (monodepth2) or depths (SC-SfMLearner). ``depth(i)`` returns depth, 1 / disparity for
    disparities (resizing 1/depth later is then resizing the disparity, as monodepth2 does)."""

    names = None

    def __init__(self, path: Path, hold: str | None):
        if hold not in ("disparity", "depth"):
            raise MgdepthError(
                f"{path} is an .npy array without names; say what it holds with --predictions-hold "
                "disparity (monodepth2's --ext_disp_to_eval file) or --predictions-hold depth "
                "(SC-SfMLearner's predictions.npy)."
            )
        if not path.is_file():
            raise MgdepthError(f"predictions file {path} does not exist.")
        try:
            maps = np.load(path, mmap_mode="r", allow_pickle=False)
        except (OSError, ValueError, EOFError) as err:
            raise MgdepthError(
                f"predictions file {path} is not a readable .npy of plain numbers ({err})."
            ) from err
        if maps.ndim == 4 and maps.shape[1] == 1:
            maps = maps[:, 0]
        if maps.ndim != 3 or maps.dtype.kind != "f":
            raise MgdepthError(
                f"{path} holds {maps.dtype} {maps.shape}; expected N floating-point (H,W) maps (N,H,W)."
            )
        self.path, self.hold, self.maps = path, hold, maps

    def __len__(self) -> int:
        return len(self.maps)

    def depth(self, i: int) -> np.ndarray:
        m = np.array(self.maps[i], dtype=np.float64)
        if self.hold == "depth":
            return m
        if not (m > 0).all():
            raise MgdepthError(f"{self.path} map {i} has disparities <= 0; cannot invert them to depth.")
        return 1.0 / m


def open_predictions(path: Path, hold: str | None) -> PredictionFile | ArrayPredictions:
    if path.suffix.lower() == ".npy":
        return ArrayPredictions(path, hold)
    if hold is not None:
        raise MgdepthError(
            "--predictions-hold is for an .npy array; mgdepth's .npz files hold depth and name each map."
        )
    return PredictionFile(path)


# --------------------------------------------------------------------------- predicting


def load_depth_model(checkpoint: Path, device: str):
    try:
        from mgdepth import api
    except ImportError as err:
        raise MgdepthError(
            f"mgdepth.api is not available ({err}); evaluate saved predictions with --predictions."
        ) from err
    return api.load_model(checkpoint, device=device)


def predict_with_model(model, images: list[np.ndarray], batch_size: int) -> list[np.ndarray]:
    """Depth (float32, each image's own size) for uint8 RGB images, ``batch_size`` at a time."""
    if batch_size < 1:
        raise MgdepthError(f"--batch-size must be at least 1, got {batch_size}")
    out: list[np.ndarray] = []
    for start in range(0, len(images), batch_size):
        batch = images[start : start + batch_size]
        depths = list(model.predict_depth(batch))
        if len(depths) != len(batch):
            raise MgdepthError(f"the model returned {len(depths)} depth maps for {len(batch)} images")
        out += [np.asarray(d, dtype=np.float32).squeeze() for d in depths]
    return out


def predict_depths(
    checkpoint: Path, images: list[np.ndarray], device: str, batch_size: int
) -> list[np.ndarray]:
    """Load ``checkpoint`` through mgdepth.api and predict every image's depth."""
    return predict_with_model(load_depth_model(checkpoint, device), images, batch_size)


def _predictions_for(
    samples: Iterable[DepthSample], args: argparse.Namespace
) -> Iterator[tuple[DepthSample, np.ndarray]]:
    """(sample, prediction) in sample order, from the saved file (matched by name) or from the model
    batch by batch. Samples are consumed lazily, so only a batch of images is ever in memory."""
    if args.predictions is not None:
        preds = open_predictions(args.predictions, args.predictions_hold)

        def count_error(count: int) -> MgdepthError:
            return MgdepthError(
                f"{args.predictions} holds {len(preds)} predictions but the {args.protocol} test set has "
                f"{count} images; predict the same split."
            )

        if isinstance(samples, list) and len(samples) != len(preds):
            raise count_error(len(samples))  # known up front: say so before evaluating anything
        if preds.names is None:  # an unnamed array: the test set's order
            count = 0
            for s in samples:
                if count == len(preds):
                    raise count_error(count + 1 + sum(1 for _ in samples))
                yield s, preds.depth(count)
                count += 1
            if count != len(preds):
                raise count_error(count)
            return
        where = {n: i for i, n in enumerate(preds.names)}
        count = 0
        for s in samples:
            if s.name not in where:
                raise MgdepthError(
                    f"{args.predictions} has no prediction named {s.name!r}; the names must be the "
                    "test set's (see docs/evaluation.md)."
                )
            count += 1
            yield s, preds.depth(where[s.name])
        if count != len(preds):
            raise count_error(count)
        return
    model = load_depth_model(args.checkpoint, args.device)
    batch: list[DepthSample] = []
    for s in itertools.chain(samples, [None]):  # None flushes the last, partial batch
        if s is not None:
            batch.append(s)
        if batch and (s is None or len(batch) == args.batch_size):
            depths = predict_with_model(model, [b.load_image() for b in batch], args.batch_size)
            yield from zip(batch, depths, strict=True)
            batch = []


# --------------------------------------------------------------------------- command


def build_samples(args: argparse.Namespace) -> Iterable[DepthSample]:
    if args.protocol == "kitti":
        if args.split is None:
            raise MgdepthError("--protocol kitti needs --split (e.g. the Eigen test_files.txt)")
        return kitti_samples(args.data, args.split, args.gt_depth, args.allow_pickle, args.velodyne_depth)
    if args.protocol == "make3d":
        return make3d_samples(args.data)
    return generic_samples(args.data, args.split)


def sc_sfmlearner_resize(pred: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """SC-SfMLearner's eval_depth.py resizing: ``1 / (resize(1 / (depth + 1e-6)) + 1e-6)``."""
    from mgdepth.evaluation.depth import resize_bilinear

    pred = np.asarray(pred, dtype=np.float64)
    if pred.shape == tuple(hw):
        return pred
    return 1.0 / (resize_bilinear(1.0 / (pred + 1e-6), hw) + 1e-6)


def _depth_by_class(inputs, data: Path, max_depth: float) -> dict[str, dict[str, dict[str, float]]]:
    """Per class group: the predictions beside a constant depth and, when the folder has a training
    split with depth, the average-layout prior of its training frames."""
    from mgdepth import baselines
    from mgdepth.data.prepared import image_size, load_scene, read_depth, read_split
    from mgdepth.evaluation.depth_classes import depth_by_class_with_baselines
    from mgdepth.io import resolve_under

    prior = None
    try:
        train = read_split(data, "train") if (data / "train.txt").is_file() else []
        depths = []
        for name in train:
            scene = load_scene(resolve_under(data, name), name)
            paths = [(f, d) for f, d in zip(scene.frames, scene.depth_paths, strict=True) if d is not None]
            depths += [read_depth(d, image_size(f)) for f, d in paths[:: max(1, len(paths) // 10)]]
        if depths and len({d.shape for d in depths}) == 1:
            prior = baselines.layout_prior(depths, max_depth=max_depth)
    except MgdepthError:
        pass  # no usable training split: the layout column is left out
    return depth_by_class_with_baselines(*inputs, prior=prior, max_depth=max_depth)


def run(args: argparse.Namespace) -> int:
    from mgdepth.evaluation.depth import (
        DEFAULT_MAX_DEPTH,
        aggregate,
        evaluate_depth_pair,
        format_depth_table,
        scale_statistics,
    )
    from mgdepth.evaluation.depth_classes import format_class_table
    from mgdepth.io import atomic_write_json

    if args.save_predictions is not None and args.checkpoint is None:
        raise MgdepthError("--save-predictions needs --checkpoint (the predictions file is already saved)")
    scaling = resolve_scaling(args)
    if scaling == "camera-height":
        return run_camera_height(args)
    median_scaling = scaling == "median"
    max_depth = DEFAULT_MAX_DEPTH[args.protocol] if args.max_depth is None else args.max_depth
    samples = build_samples(args)
    per_image, kept_names, kept_depths = [], [], []
    # Per-class breakdown (generic protocol, data with class maps): the arrays are kept for it.
    by_class_inputs: tuple[list, list, list] | None = None
    if args.protocol == "generic" and median_scaling and all(s.load_classes is not None for s in samples):
        by_class_inputs = ([], [], [])
    from tqdm import tqdm

    total = len(samples) if isinstance(samples, list) else None
    pairs = tqdm(_predictions_for(samples, args), total=total, unit="img", disable=None, leave=False)
    for sample, pred in pairs:
        gt = sample.load_gt()
        if args.resize == "sc-sfmlearner" and args.protocol != "make3d":
            pred = sc_sfmlearner_resize(pred, gt.shape)
        try:
            metrics = evaluate_depth_pair(
                pred,
                gt,
                args.protocol,
                args.crop,
                median_scaling,
                args.min_depth,
                max_depth,
                resize="inverse" if args.resize == "disparity" else "depth",
            )
        except MgdepthError as err:
            raise MgdepthError(f"image {sample.name}: {err}") from err
        per_image.append({"name": sample.name, **metrics})
        if by_class_inputs is not None:
            for kept, value in zip(by_class_inputs, (pred, gt, sample.load_classes()), strict=True):
                kept.append(value)
        if args.save_predictions is not None:
            kept_names.append(sample.name)
            kept_depths.append(pred)
    if args.save_predictions is not None:
        save_predictions(args.save_predictions, kept_names, kept_depths)
        print(f"wrote {args.save_predictions}")

    summary = aggregate(per_image)
    label = {
        "kitti": f"KITTI ({args.crop} crop, cap {max_depth:g} m)",
        "make3d": f"Make3D (C1, cap {max_depth:g} m)",
        "generic": f"{args.data.name} (cap {max_depth:g} m)",
    }[args.protocol]
    print(format_depth_table(summary, name=label))
    scales = scale_statistics([m["scale"] for m in per_image]) if median_scaling else None
    if scales:
        med, spread = scales["median"], scales["std_over_median"]
        print(f"median scaling ratios: median {med:.3f}, std/median {spread:.3f}")
    print(f"{len(per_image)} images")
    by_class = None
    if by_class_inputs is not None:
        by_class = _depth_by_class(by_class_inputs, args.data, max_depth)
        print(format_class_table(by_class))
    if args.json:
        atomic_write_json(
            args.json,
            {
                **summary,
                "protocol": args.protocol,
                "crop": args.crop
                if args.protocol == "kitti"
                else ("central 21 gt rows" if args.protocol == "make3d" else "none"),
                "median_scaling": median_scaling,
                "resize": args.resize,
                "min_depth": args.min_depth,
                "max_depth": max_depth,
                "rmse_log_base": "10" if args.protocol == "make3d" else "e",
                "n_images": len(per_image),
                "scale_ratios": scales,
                "data": str(args.data),
                "source": str(args.checkpoint or args.predictions),
                **({"by_class": by_class} if by_class is not None else {}),
                "per_image": per_image,
            },
        )
        print(f"wrote {args.json}")
    return 0


# --------------------------------------------------------------------------- camera-height scaling


def resolve_scaling(args: argparse.Namespace) -> str:
    scaling = getattr(args, "scaling", None)
    if scaling is None:
        return "none" if args.no_median_scaling else "median"
    if args.no_median_scaling and scaling != "none":
        raise MgdepthError(f"--no-median-scaling contradicts --scaling {scaling}; give one of them.")
    return scaling


def run_camera_height(args: argparse.Namespace) -> int:
    """eval-depth with each prediction scaled by its road plane (mgdepth.evaluation.camera_height)."""
    from tqdm import tqdm

    from mgdepth.evaluation.camera_height import CameraHeightEvaluation, format_summary
    from mgdepth.evaluation.depth import DEFAULT_MAX_DEPTH, format_depth_table
    from mgdepth.geometry import resize_intrinsics
    from mgdepth.io import atomic_write_json

    if args.protocol == "make3d":
        raise MgdepthError(
            "--scaling camera-height needs each image's intrinsics and a road; Make3D has neither "
            "(use --protocol kitti or generic)."
        )
    max_depth = DEFAULT_MAX_DEPTH[args.protocol] if args.max_depth is None else args.max_depth
    ev = CameraHeightEvaluation(args.camera_height, args.scale_per, args.max_tilt, args.protocol)
    samples = build_samples(args)
    kept_names, kept_depths = [], []
    total = len(samples) if isinstance(samples, list) else None
    pairs = tqdm(_predictions_for(samples, args), total=total, unit="img", disable=None, leave=False)
    for sample, pred in pairs:
        K, hw = sample.load_intrinsics()
        K = resize_intrinsics(K, hw, pred.shape[-2:]) if tuple(pred.shape[-2:]) != tuple(hw) else K
        try:
            ev.add(
                sample.name, np.asarray(pred).squeeze(), sample.load_gt(), K, protocol=args.protocol,
                crop=args.crop, min_depth=args.min_depth, max_depth=max_depth,
            )
        except MgdepthError as err:
            raise MgdepthError(f"image {sample.name}: {err}") from err
        if args.save_predictions is not None:
            kept_names.append(sample.name)
            kept_depths.append(pred)
    if args.save_predictions is not None:
        save_predictions(args.save_predictions, kept_names, kept_depths)
        print(f"wrote {args.save_predictions}")
    summary = ev.summary()
    print(format_depth_table(summary["metrics"], name=f"camera height {args.camera_height:g} m"))
    print(format_depth_table(summary["median_scaled_same_images"], name="median-scaled, same images"))
    print(format_summary(summary))
    if args.json:
        atomic_write_json(
            args.json,
            {
                **summary["metrics"],
                "scaling": "camera-height",
                **summary,
                "protocol": args.protocol,
                "crop": args.crop if args.protocol == "kitti" else "none",
                "min_depth": args.min_depth,
                "max_depth": max_depth,
                "data": str(args.data),
                "source": str(args.checkpoint or args.predictions),
                "per_image": ev.per_image,
                "refused": ev.refused,
            },
        )
        print(f"wrote {args.json}")
    return 0
