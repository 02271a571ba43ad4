"""What ``predict-depth`` adds for the user's own camera: intrinsics, lens undistortion, metric scale
from ``--camera-height`` (per frame, or a running scale per folder/video), point clouds, and the
``depth_info.json`` that says which units the outputs are in."""

from __future__ import annotations

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from mgdepth.commands.paths import declare
from mgdepth.errors import MgdepthError
from mgdepth.safe_paths import OUTPUT_FILE

INFO_NAME = "depth_info.json"
RELATIVE_UNITS = "relative (network scale: up to an unknown factor)"
METRIC_UNITS = "metres"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from mgdepth.commands.camera_options import add_camera_arguments, add_camera_height_arguments

    add_camera_height_arguments(parser, "depth")
    parser.add_argument(
        "--scale-per",
        choices=("sequence", "frame"),
        default="sequence",
        help="with --camera-height: one running scale per folder or video (the median of its frames' "
        "road-plane scales so far; default), or each frame by its own road plane",
    )
    parser.add_argument(
        "--sequence-scale",
        choices=("road", "parallax"),
        default="road",
        help="with --camera-height and --scale-per sequence: road (default): the running median of the "
        "frames' road-plane scales, one pass; parallax: a first pass over each folder or video runs "
        "predict-trajectory's metric trajectory and takes the depth scale at which the whole image's "
        "parallax agrees with the translation the road gives (docs/metric.md; needs a moving camera, "
        "falls back to road otherwise; measured with --camera-pitch, worse with the free plane fit)",
    )
    from mgdepth.commands.camera_options import add_parallax_refine_argument

    add_parallax_refine_argument(parser)
    declare(
        parser.add_argument(
            "--pointcloud",
            type=Path,
            default=None,
            metavar="OUT.ply",
            help="also write a coloured point cloud (binary PLY, camera frame x right, y down, z forward; "
            "metres with --camera-height): OUT.ply for one image, OUT_<frame>.ply for several",
        ),
        OUTPUT_FILE,
    )
    parser.add_argument(
        "--pointcloud-max-depth",
        type=float,
        default=None,
        metavar="D",
        help="leave points farther than D (the depth's units) out of the point cloud",
    )
    add_camera_arguments(parser)


class DepthMetric:
    """Per run: resolves each frame's camera, undistorts, scales and records (see the module
    docstring). ``prepare`` runs before the network, ``finish`` after it."""

    def __init__(self, args: argparse.Namespace, single_image: bool) -> None:
        from mgdepth.commands.camera_options import (
            camera_sources_given,
            parallax_refine_steps,
            plane_fit_options,
        )
        from mgdepth.metric.policy import ScalePolicy
        from mgdepth.metric.road_plane import check_camera_height

        self.args = args
        self.out: Path = args.out
        self.height = None if args.camera_height is None else check_camera_height(args.camera_height)
        self.fit_options = plane_fit_options(args)
        self.parallax_refine_steps = parallax_refine_steps(args)
        if args.pointcloud_max_depth is not None:
            from mgdepth.limits import check_range

            check_range("depth_cap", args.pointcloud_max_depth, "--pointcloud-max-depth")
        if args.pointcloud is not None and args.pointcloud.suffix.lower() != ".ply":
            raise MgdepthError(f"--pointcloud {args.pointcloud} must name a .ply file.")
        # The per-frame scale policy (mgdepth.metric.policy); None without --camera-height: relative depth.
        self.policy = None if self.height is None else ScalePolicy(
            self.height, self.fit_options, args.scale_per, args.sequence_scale
        )
        self.single_image = single_image
        self.needs_camera = self.height is not None or args.pointcloud is not None
        self.use_camera = self.needs_camera or camera_sources_given(args)
        self.units = METRIC_UNITS if self.height is not None else RELATIVE_UNITS
        self._cameras: dict[tuple[int, int], object] = {}
        self._undistorters: dict[tuple[int, int], object] = {}
        self.records: dict[str, dict] = {}
        self.described: list[str] = []
        self.previous = self._read_info()

    @property
    def refused(self) -> int:
        """Frames refused so far (no road plane and no running scale)."""
        return 0 if self.policy is None else self.policy.refused

    # ------------------------------------------------------------------ before the run

    def _read_info(self) -> dict:
        path = self.out / INFO_NAME
        if not path.is_file():
            return {}
        try:
            info = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, json.JSONDecodeError):
            return {}
        if not isinstance(info, dict):
            return {}
        same = info.get("units") == self.units and info.get("camera_height") == self.height
        if not same and not self.args.overwrite:
            raise MgdepthError(
                f"{self.out} holds depth in {info.get('units')!r} (camera height "
                f"{info.get('camera_height')}), "
                f"this run writes {self.units!r} (camera height {self.height}); use another --out, or "
                "--overwrite to redo every frame."
            )
        return info if same else {}

    def extra_paths(self, base: Path) -> dict[str, Path]:
        if self.args.pointcloud is None:
            return {}
        if self.single_image:
            return {"ply": self.args.pointcloud}
        name = str(base.relative_to(self.out)).replace("/", "_").replace("\\", "_")
        pc = self.args.pointcloud
        return {"ply": pc.with_name(f"{pc.stem}_{name}.ply")}

    # ------------------------------------------------------------------ per frame

    def _camera(self, hw: tuple[int, int], source: Path | None):
        from mgdepth.commands.camera_options import (
            camera_from_args,
            camera_sources_given,
            missing_camera_message,
        )

        if not self.use_camera:
            return None
        exif = source if not camera_sources_given(self.args) else None
        if exif is None and hw in self._cameras:
            return self._cameras[hw]
        camera = camera_from_args(self.args, hw, exif_image=exif)
        if camera is None:
            if self.needs_camera:
                what = "--camera-height" if self.height is not None else "--pointcloud"
                where = f" ({source} has no EXIF focal length)" if source is not None else ""
                raise MgdepthError(missing_camera_message(what) + where)
            return None
        if exif is None:
            self._cameras[hw] = camera
        text = camera.describe()
        if text not in self.described:
            self.described.append(text)
            print(text)
        return camera

    def prepare(self, image: np.ndarray, source: Path | None):
        """(image to predict, its camera or None): undistorted when the camera has distortion."""
        from mgdepth.camera.undistort import undistorter_for

        camera = self._camera(tuple(image.shape[:2]), source)
        if camera is None or not camera.distorted:
            return image, camera
        key = (camera.hw, camera.model, tuple(np.asarray(camera.distortion)), tuple(camera.K.reshape(-1)))
        if key not in self._undistorters:
            self._undistorters[key] = undistorter_for(camera)
        return self._undistorters[key](image), camera

    def precompute_parallax_scales(self, plans, model, batch_size: int) -> None:
        """``--sequence-scale parallax``: for every folder or video, a first pass
        (:func:`mgdepth.inference.metric_trajectory.parallax_scale`) gives its parallax scale; a sequence
        without one (camera at rest, frames of several sizes) keeps the road's running scale."""
        if self.policy is None or not self.policy.wants_parallax:
            return
        from mgdepth.commands.inputs import frames_of
        from mgdepth.inference.metric_trajectory import parallax_scale
        from mgdepth.metric.parallax import ParallaxScale

        for plan in plans:
            if plan.kind == "image":
                continue
            cameras: list = []

            def frames(plan=plan, cameras=cameras):
                for _, load, source in frames_of([plan]):
                    image, camera = self.prepare(load(), source)
                    cameras.append(camera)
                    yield image

            stream = frames()
            first = next(stream, None)
            if first is None:
                continue
            try:
                parallax = parallax_scale(
                    model, itertools.chain([first], stream), cameras[0].K, self.height, batch_size=batch_size,
                    refine_steps=self.parallax_refine_steps, fit_options=self.fit_options,
                )
            except MgdepthError as err:
                parallax = ParallaxScale.failed(str(err))
            finally:
                stream.close()
            self.policy.set_parallax(str(plan.out_dir.relative_to(self.out)), parallax)

    def finish(self, base: Path, depth: np.ndarray, camera) -> np.ndarray | None:
        """The depth to write (metric with --camera-height), or None for a refused frame."""
        name = str(base.relative_to(self.out))
        record: dict = {"units": self.units}
        if camera is not None:
            record["intrinsics"] = camera.K.tolist()
            if camera.distorted:
                record["undistorted"] = True
        if self.policy is None:
            self.records[name] = record
            return depth
        sequence = str(base.parent.relative_to(self.out)) if base.parent != self.out else None
        frame = self.policy.scale(depth, camera.K, sequence)
        self.records[name] = {**record, **frame.record()}
        return None if frame.refused else frame.scaled(depth)

    def write_extra(self, paths: dict[str, Path], depth: np.ndarray, image: np.ndarray, camera) -> None:
        if "ply" not in paths:
            return
        from mgdepth.metric.pointcloud import write_point_cloud

        comment = f"mgdepth predict-depth; units {self.units}; camera frame x right, y down, z forward"
        write_point_cloud(paths["ply"], depth, camera.K, image, self.args.pointcloud_max_depth, comment)

    # ------------------------------------------------------------------ after the run

    def summary(self) -> str:
        if self.policy is None:
            return "depth is relative (network scale); give --camera-height METRES for metric depth"
        scales = [r["scale"] for r in self.records.values() if r.get("scale") is not None]
        from mgdepth.commands.camera_options import describe_plane_fit

        text = f"metric depth from camera height {self.height:g} m ({describe_plane_fit(self.fit_options)})"
        if scales:
            text += f": scale median {np.median(scales):.4g} (min {min(scales):.4g}, max {max(scales):.4g})"
        used, measured = self.policy.parallax_used(), len(self.policy.parallax)
        if used:
            text += f"; {used} sequence(s) scaled by their parallax with the road's translation"
        if used < measured:
            text += f" ({measured - used} kept the road's scale: reasons in {self.out / INFO_NAME})"
        if self.refused:
            text += f"; {self.refused} frame(s) refused (no road plane; reasons in {self.out / INFO_NAME})"
        road_sequences = self.policy.scale_per == "sequence" and self.policy.sequence_scale == "road"
        if self.policy.sequences and road_sequences:
            text += ("; the road plane's sequence scale measured 2-6 % high on the built-in world: "
                     "--sequence-scale parallax with --camera-pitch scales by the video's parallax instead "
                     "(within 2 % there; docs/metric.md)")
        return text

    def write_info(self) -> None:
        if not self.records:
            return
        from mgdepth.io import atomic_write_json

        previous = self.previous.get("frames")
        frames = dict(previous) if isinstance(previous, dict) else {}
        frames.update(self.records)
        policy = self.policy.summary() if self.policy is not None else {}
        atomic_write_json(
            self.out / INFO_NAME,
            {
                "units": self.units,
                "camera_height": self.height,
                "scale_per": policy.get("scale_per"),
                "plane_fit": policy.get("plane_fit"),
                "png16": "uint16 = depth * 256",
                "intrinsics_sources": self.described,
                "sequence_scale": policy.get("sequence_scale"),
                "sequences": policy.get("sequences", {}),
                **({"parallax": policy["parallax"]} if policy.get("parallax") else {}),
                "frames": frames,
            },
        )
