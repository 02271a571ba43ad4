"""Python API for inference: load a checkpoint once, predict depth, poses, trajectories and masks.

    from mgdepth.api import load_model
    model = load_model("runs/kitti")            # a run folder (best, else last) or a checkpoint
    depth = model.predict_depth(image)          # uint8 HxWx3 -> float32 HxW, depth = 1 / disparity

Images are resized to the network's input size (``model.height`` x ``model.width``, from the
checkpoint's config) with antialiased bilinear interpolation (PIL's ``BILINEAR``, what the preparers
use), and each predicted disparity is resized back to its image's own size before ``depth = 1/disp``.
Depth is in the network's own (monocular, relative) scale, unless a camera height is given: then
the road plane fitted to each depth map makes it metric (``predict_depth(image, camera_height=1.65,
intrinsics=K)``; ``predict_metric_depth`` also returns the plane and scale; :mod:`mgdepth.metric.road_plane`).

Relative poses (see :func:`mgdepth.poses.trajectory.combine_snippet_transforms`): the PoseNet sees snippets of
``sequence_length`` frames with the target in the middle and returns ``T_target->source``. The snippet
centred at frame i gives ``T_{i->i+1}`` directly (forward estimate); the snippet centred at i+1 gives
``T_{i+1->i}``, whose inverse is a second (backward) estimate. ``combine="average"`` (default) averages
the two where both exist (translations averaged, rotations by the quaternion midpoint); ``"forward"``
takes the forward one. Pairs at the ends use whichever snippet exists. Trajectories chain the
transforms with no per-snippet rescaling: ``P_0 = I``, ``P_{i+1} = P_i @ inv(T_{i->i+1})``; the
scale-consistency loss, Eq. (6), is what makes one scale hold along the whole sequence.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from mgdepth.camera.intrinsics import resize_checked
from mgdepth.checkpoint import load_networks, resolve_checkpoint
from mgdepth.config import Config
from mgdepth.errors import MgdepthError
from mgdepth.geometry import (
    disparity_to_depth,
    pose_vec_to_mat,
    sample,
    source_coordinates,
)
from mgdepth.inference.frames import KeptFrames, as_uint8_image, check_pose_options, checked_intrinsics
from mgdepth.inference.metric_trajectory import metric_trajectory
from mgdepth.inference.pose_refine import refine_relative_poses
from mgdepth.inference.resize import resize_image
from mgdepth.losses import boolean_mask, mask_processing
from mgdepth.metric.road_plane import NoGroundPlaneError, check_camera_height, estimate_scale
from mgdepth.metric.trajectory import LengthTrust, MetricTrajectory
from mgdepth.networks.fuse import finest_only, prepare_for_inference
from mgdepth.perf import resolve_device
from mgdepth.poses import rigid_inverse
from mgdepth.poses.trajectory import COMBINE_MODES, chain_relative_poses, combine_snippet_transforms

__all__ = [
    "COMBINE_MODES",
    "DepthPoseModel",
    "MaskPrediction",
    "MetricDepth",
    "LengthTrust",
    "MetricTrajectory",
    "chain_relative_poses",
    "combine_snippet_transforms",
    "load_model",
]


# --------------------------------------------------------------------------- results


@dataclass
class MaskPrediction:
    """What the generator sees for one snippet, at the network size (h, w), S = number of sources.

    Images are float32 RGB in [0, 1], (.., h, w, 3); masks (S, h, w)."""

    target: np.ndarray  # I_t (h,w,3)
    sources: np.ndarray  # I_s (S,h,w,3), temporal order
    depth: np.ndarray  # target depth (h,w), 1 / finest disparity
    poses: np.ndarray  # (S,4,4) float64 T_target->source
    masks: np.ndarray  # MaskNet M at the finest scale (S,h,w), float32 in (0,1)
    boolean_masks: np.ndarray  # M_b, Eq. (12): M > theta (S,h,w) bool
    synthesized: np.ndarray  # Î_s, inverse warp of each source (Eq. (3)) (S,h,w,3)
    valid: np.ndarray  # geometric validity of Î_s (inside the source, in front) (S,h,w) bool
    masked_target: np.ndarray  # I_t^{M_b} = M_b I_t, Eq. (13) (S,h,w,3): the discriminator's real input
    masked_synthesized: np.ndarray  # Î_s^{M_b} = M_b Î_s, Eq. (14) (S,h,w,3): its fake input
    float_masked_target: np.ndarray  # I_t^{M_f} = M I_t, Eq. (16) (S,h,w,3), for Fig. 5's comparison
    theta: float  # the threshold of Eq. (12), from the checkpoint's config


@dataclass
class MetricDepth:
    """One image's depth made metric by its road plane (:meth:`DepthPoseModel.predict_metric_depth`).

    ``depth`` is None (and ``reason`` says why) when no road plane was found; ``relative_depth`` is
    the network's own output either way, and ``depth = scale * relative_depth``."""

    depth: np.ndarray | None  # float32 HxW metres
    relative_depth: np.ndarray  # float32 HxW, the network's scale
    scale: float | None
    plane: object | None  # mgdepth.metric.road_plane.GroundPlane, in relative_depth's units
    reason: str | None
    camera_height: float

    @property
    def ok(self) -> bool:
        return self.depth is not None


# --------------------------------------------------------------------------- the model


class DepthPoseModel:
    """A loaded checkpoint on one device. Build it with :func:`load_model`.

    ``height``/``width`` are the network input size; ``config`` the checkpoint's :class:`Config`.
    All predictions run under ``torch.inference_mode`` with the BatchNorm-folded DepthNet.
    """

    def __init__(self, nets, config: Config, device: torch.device, checkpoint: Path | None = None) -> None:
        self.config = config
        self.device = device
        self.checkpoint = checkpoint
        self.height, self.width = int(config.height), int(config.width)
        self.sequence_length = int(config.sequence_length)
        self._channels_last = True
        self.depth_net = finest_only(
            prepare_for_inference(nets.depth, channels_last=self._channels_last)
        ).eval()
        # None where the checkpoint holds no PoseNet (a peer's DepthNet converted alone).
        self.pose_net = None if "pose" in nets.absent else nets.pose.eval().requires_grad_(False)
        # Kept for the diagnostics (is the discriminator fooled, and by what): None without the GAN.
        self.discriminator = nets.disc.eval().requires_grad_(False) if nets.disc is not None else None

    def __repr__(self) -> str:
        return (
            f"DepthPoseModel({self.checkpoint}, {self.config.depth_encoder}, {self.width}x{self.height}, "
            f"sequence_length={self.sequence_length}, device={self.device})"
        )

    # ------------------------------------------------------------------ preprocessing

    def _resize(self, x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
        if tuple(x.shape[-2:]) == tuple(hw):
            return x
        return F.interpolate(x, size=hw, mode="bilinear", align_corners=False, antialias=True)

    def _image_tensor(self, image: np.ndarray) -> torch.Tensor:
        """uint8 HxWx3 -> (1,3,h,w) float in [0,1] at the network size, on the device, resized as the
        model's own project does it (``config.input_resize``, :mod:`mgdepth.inference.resize`)."""
        return resize_image(image, (self.height, self.width), self.config.input_resize, self.device)

    def _inputs(self, images) -> tuple[list, bool]:
        """(list of per-image items, single) where an item is a uint8 array or a (3,H,W) float tensor."""
        if isinstance(images, torch.Tensor):
            x = images
            if x.dim() == 3:
                x, single = x[None], True
            else:
                single = False
            if x.dim() != 4 or x.shape[1] != 3 or not x.is_floating_point():
                raise MgdepthError(
                    f"image tensors must be float (B,3,H,W) or (3,H,W) in [0, 1], got {x.dtype} "
                    f"{tuple(images.shape)}"
                )
            if x.numel() and (not torch.isfinite(x).all() or x.min() < -1e-3 or x.max() > 1.0 + 1e-3):
                raise MgdepthError(
                    "image tensor values must lie in [0, 1] (finite); divide 0..255 images by 255."
                )
            return list(x.unbind(0)), single
        if isinstance(images, np.ndarray) and images.ndim == 3:
            return [as_uint8_image(images, "the image")], True
        if isinstance(images, np.ndarray) and images.ndim == 4:
            return [as_uint8_image(im, f"image {i}") for i, im in enumerate(images)], False
        if isinstance(images, Sequence) and not isinstance(images, str | bytes):
            return [as_uint8_image(im, f"image {i}") for i, im in enumerate(images)], False
        raise MgdepthError(
            f"predict_depth takes a uint8 HxWx3 array, a list of them or a float (B,3,H,W) tensor, "
            f"not {type(images).__name__}."
        )

    def _network_input(self, item) -> tuple[torch.Tensor, tuple[int, int]]:
        if isinstance(item, torch.Tensor):
            x = item.to(self.device, torch.float32)[None]
            return self._resize(x, (self.height, self.width)), (int(item.shape[1]), int(item.shape[2]))
        return self._image_tensor(item), (int(item.shape[0]), int(item.shape[1]))

    def _disparity(self, batch: torch.Tensor) -> torch.Tensor:
        if self._channels_last:
            batch = batch.contiguous(memory_format=torch.channels_last)
        return self.depth_net(batch).float()

    # ------------------------------------------------------------------ depth

    def predict_depth(
        self,
        images,
        batch_size: int = 8,
        camera_height: float | None = None,
        intrinsics=None,
        camera_pitch_deg: float | None = None,
    ):
        """Depth for one uint8 HxWx3 image (-> float32 HxW), a list of them of any sizes (-> list), or a
        float tensor (B,3,H,W) in [0,1] (-> list of B arrays). Each map has its input's size.

        With ``camera_height`` (metres above the road, KITTI 1.65) and ``intrinsics`` (3x3 at the
        images' size, or one per image) the depth is metric, scaled by the road plane of each image
        (:meth:`predict_metric_depth` also returns the plane and the scale); an image without a road
        plane raises :class:`mgdepth.metric.road_plane.NoGroundPlaneError`. ``camera_pitch_deg``: the
        camera's known mounting pitch (0 = level), which fixes the road's normal (docs/metric.md)."""
        if camera_height is not None:
            fit = {} if camera_pitch_deg is None else {"camera_pitch_deg": camera_pitch_deg}
            results = self.predict_metric_depth(images, intrinsics, camera_height, batch_size, **fit)
            single = not isinstance(results, list)
            for i, r in enumerate([results] if single else results):
                if not r.ok:
                    raise NoGroundPlaneError(f"image {i}: {r.reason}")
            return results.depth if single else [r.depth for r in results]
        if intrinsics is not None or camera_pitch_deg is not None:
            raise MgdepthError(
                "intrinsics and camera_pitch_deg are only used with camera_height (metric depth); pass it."
            )
        if batch_size < 1:
            raise MgdepthError(f"batch_size must be >= 1, got {batch_size}")
        items, single = self._inputs(images)
        out: list[np.ndarray] = []
        with torch.inference_mode():
            for start in range(0, len(items), batch_size):
                prepared = [self._network_input(item) for item in items[start : start + batch_size]]
                disp = self._disparity(torch.cat([x for x, _ in prepared]))
                for k, (_, hw) in enumerate(prepared):
                    d = self._resize(disp[k : k + 1], hw)  # in place below: one full-size map, not three
                    out.append(torch.reciprocal_(d)[0, 0].cpu().numpy().astype(np.float32, copy=False))
        return out[0] if single else out

    def predict_metric_depth(
        self, images, intrinsics, camera_height: float = 1.65, batch_size: int = 8, **fit_options
    ):
        """:class:`MetricDepth` (metric depth, scale, road plane, or the reason it was refused) for
        one image (-> one) or several (-> list), each scaled by its own road plane so that the camera
        sits ``camera_height`` metres above it (:mod:`mgdepth.metric.road_plane`; ``fit_options`` go to
        its ``fit_ground_plane``). ``intrinsics``: 3x3 at the images' size, or a list, one per image.
        For a whole sequence, :class:`mgdepth.metric.road_plane.SequenceScale` gives one robust scale."""
        camera_height = check_camera_height(camera_height)
        if intrinsics is None:
            raise MgdepthError(
                "metric depth needs the camera intrinsics (3x3 at the image size) to find the road "
                "plane; pass intrinsics=K."
            )
        depths = self.predict_depth(images, batch_size)
        single = not isinstance(depths, list)
        depths = [depths] if single else depths
        Ks = np.asarray(intrinsics, dtype=np.float64)
        if Ks.shape == (3, 3):
            Ks = np.broadcast_to(Ks, (len(depths), 3, 3))
        if Ks.shape != (len(depths), 3, 3):
            raise MgdepthError(
                f"intrinsics must be one 3x3 matrix or one per image ({len(depths)}), got shape {Ks.shape}"
            )
        out = []
        for depth, K in zip(depths, Ks, strict=True):
            est = estimate_scale(depth, K, camera_height, **fit_options)
            metric = (depth * np.float32(est.scale)).astype(np.float32) if est.ok else None
            out.append(MetricDepth(metric, depth, est.scale, est.plane, est.reason, camera_height))
        return out[0] if single else out

    # ------------------------------------------------------------------ poses

    def _checked_pose_net(self):
        if self.pose_net is None:
            raise MgdepthError(
                f"checkpoint {self.checkpoint} holds a DepthNet only (a peer's depth file converted without "
                "its pose file); convert it with the pose file too (mgdepth convert ... --pose FILE) to "
                "predict poses and trajectories."
            )
        return self.pose_net

    def _run_pose(self, snippets: list[torch.Tensor]) -> np.ndarray:
        """(B, L, 3, h, w) snippets -> (B, S, 4, 4) float64 T_target->source."""
        pose_net = self._checked_pose_net()
        batch = torch.stack(snippets)
        half = self.sequence_length // 2
        target = batch[:, half]
        sources = torch.cat([batch[:, :half], batch[:, half + 1 :]], dim=1)
        poses, _ = pose_net(target, sources)
        return pose_vec_to_mat(poses.double(), self.config.rotation_mode).cpu().numpy()

    def _snippet_transforms(
        self, frames: Iterable[np.ndarray], batch_size: int, kept: KeptFrames | None = None
    ) -> np.ndarray:
        """Stream the frames through the PoseNet, snippet by snippet; only ``sequence_length`` resized
        frames plus one batch of snippets are held at a time (and, with ``kept``, every frame at the
        network size as uint8, for the refinement). Returns (N - L + 1, S, 4, 4)."""
        if batch_size < 1:
            raise MgdepthError(f"batch_size must be >= 1, got {batch_size}")
        length = self.sequence_length
        window: deque[torch.Tensor] = deque(maxlen=length)
        pending: list[torch.Tensor] = []
        results: list[np.ndarray] = []
        first_hw: tuple[int, int] | None = None
        count = 0
        with torch.inference_mode():
            for frame in frames:
                image = as_uint8_image(frame, f"frame {count}")
                if first_hw is None:
                    first_hw = image.shape[:2]
                elif image.shape[:2] != first_hw:
                    raise MgdepthError(
                        f"frame {count} is {image.shape[1]}x{image.shape[0]} but frame 0 is "
                        f"{first_hw[1]}x{first_hw[0]}; all frames of a sequence must share one size."
                    )
                window.append(self._image_tensor(image)[0])
                if kept is not None:
                    kept.frame_hw = first_hw
                    kept.images.append((window[-1] * 255.0).round().to(torch.uint8))
                count += 1
                if len(window) == length:
                    pending.append(torch.stack(tuple(window)))
                    if len(pending) == batch_size:
                        results.append(self._run_pose(pending))
                        pending = []
            if pending:
                results.append(self._run_pose(pending))
        if count < length:
            raise MgdepthError(
                f"{count} frame(s) given; this model's PoseNet needs at least sequence_length={length} "
                "consecutive frames."
            )
        return np.concatenate(results)

    def predict_snippet_poses(self, frames: Iterable[np.ndarray], batch_size: int = 8) -> np.ndarray:
        """PoseNet's raw output per snippet: (N - L + 1, L - 1, 4, 4) float64 ``T_target->source`` for
        N >= ``sequence_length`` (L) consecutive uint8 HxWx3 frames; snippet k has frames k .. k+L-1,
        its target is the middle one and its sources the others in order (for L = 3: k and k+2).
        :meth:`predict_relative_poses` chains these into frame-to-frame motion."""
        return self._snippet_transforms(frames, batch_size)

    def predict_relative_poses(
        self,
        frames: Iterable[np.ndarray],
        batch_size: int = 8,
        combine: str = "average",
        refine_steps: int = 0,
        intrinsics: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N-1,4,4) float64 T_{i->i+1}, mapping points of camera i into camera i+1, for N >=
        ``sequence_length`` consecutive uint8 HxWx3 frames of one camera (see the module docstring).

        ``refine_steps`` > 0 then refines each pair photometrically against the DepthNet's depth of
        frame i+1 (:mod:`mgdepth.inference.pose_refine`, not in the paper); it needs ``intrinsics``, the 3x3
        camera matrix at the frames' own size, and keeps every frame at the network size (h*w*3 bytes
        each) until the end."""
        check_pose_options(combine, refine_steps)
        K = checked_intrinsics(intrinsics) if refine_steps else None
        kept = KeptFrames() if refine_steps else None
        return self._relative_poses(frames, batch_size, combine, refine_steps, K, kept)

    def _relative_poses(
        self, frames, batch_size: int, combine: str, refine_steps: int, K, kept: KeptFrames | None
    ) -> np.ndarray:
        """PoseNet's combined T_{i->i+1}, refined when ``refine_steps`` (then ``kept`` and ``K`` are set);
        ``kept``, when given, is filled with every frame at the network size."""
        relative = combine_snippet_transforms(self._snippet_transforms(frames, batch_size, kept), combine)
        if not refine_steps:
            return relative
        return self._refine(relative, kept, K, refine_steps, batch_size)

    def _refine(
        self, relative: np.ndarray, kept: KeptFrames, K: np.ndarray, steps: int, batch_size: int
    ) -> np.ndarray:
        """Photometric refinement of every T_{i->i+1}, in chunks of ``2 * batch_size`` pairs."""
        K_net = resize_checked(K, kept.frame_hw, (self.height, self.width), "the intrinsics")
        K_net = torch.as_tensor(K_net, dtype=torch.float32, device=self.device)
        out = relative.copy()
        chunk = 2 * batch_size
        for start in range(0, len(relative), chunk):
            pairs = range(start, min(start + chunk, len(relative)))
            targets = torch.stack([kept.images[i + 1] for i in pairs]).float() / 255.0
            sources = torch.stack([kept.images[i] for i in pairs]).float() / 255.0
            with torch.inference_mode():
                depth = disparity_to_depth(self._disparity(targets))
            # The pair's target is frame i+1, so it starts from T_{i+1->i} = inv(T_{i->i+1}).
            T_init = torch.as_tensor(rigid_inverse(relative[start : start + len(pairs)]), device=self.device)
            cfg = self.config
            refined = refine_relative_poses(
                targets, sources, depth, T_init.float(), K_net, steps, cfg.alpha3, cfg.rotation_mode
            )
            out[start : start + len(pairs)] = rigid_inverse(refined.double().cpu().numpy())
        return out

    def predict_trajectory(
        self,
        frames: Iterable[np.ndarray],
        batch_size: int = 8,
        combine: str = "average",
        refine_steps: int = 0,
        intrinsics: np.ndarray | None = None,
    ) -> np.ndarray:
        """(N,4,4) camera-to-world poses, P_0 = I, P_{i+1} = P_i @ inv(T_{i->i+1}), unscaled.

        ``frames`` may be a generator (e.g. video frames): memory stays bounded by one batch (without
        refinement; see :meth:`predict_relative_poses` for ``refine_steps`` and ``intrinsics``)."""
        return chain_relative_poses(
            self.predict_relative_poses(frames, batch_size, combine, refine_steps, intrinsics)
        )

    def predict_metric_trajectory(
        self,
        frames: Iterable[np.ndarray],
        intrinsics: np.ndarray,
        camera_height: float = 1.65,
        translation: str = "sequence",
        batch_size: int = 8,
        combine: str = "average",
        refine_steps: int = 0,
        scale_every: int = 1,
        parallax: bool = False,
        length_trust: LengthTrust | None = None,
        **fit_options,
    ) -> MetricTrajectory:
        """A trajectory in metres from the camera's height above the road (:mod:`mgdepth.metric.trajectory`).

        The depth's scale is the median of the road-plane scales
        (:func:`mgdepth.metric.road_plane.estimate_scale` with ``fit_options``) of every ``scale_every``-th
        frame, fitted to the DepthNet's depth at the network size; ``translation`` ("sequence", "frame"
        or "posenet") says how the translations' length is set against the road, searched on the steps
        into those frames. ``parallax=True`` also
        searches every step over all in-view pixels (twice the search's time) for
        ``image_length_factor`` and ``parallax_depth_scale``. ``length_trust``
        (:class:`mgdepth.metric.trajectory.LengthTrust`, default its defaults): when the road search is
        trusted, per sequence, and the depth-scale fallback where it is not (``scale_source``,
        ``scale_source_reason`` of the result). ``intrinsics``: 3x3 at the frames' own
        size. Keeps every frame at the network size (h*w*3 bytes each) until the end; raises
        :class:`MgdepthError` when no frame has a road plane."""
        return metric_trajectory(
            self, frames, intrinsics, camera_height, translation, batch_size, combine, refine_steps,
            scale_every, parallax, fit_options, length_trust,
        )

    # ------------------------------------------------------------------ masks

    def discriminate(self, images: np.ndarray) -> np.ndarray:
        """The discriminator's logits (N,) for float RGB images (N,h,w,3) in [0, 1] at the network size
        (e.g. the real and fake inputs of :meth:`predict_masks`); > 0 means "real"."""
        if self.discriminator is None:
            raise MgdepthError(f"checkpoint {self.checkpoint} has no discriminator (use_gan=false).")
        x = torch.as_tensor(np.asarray(images, dtype=np.float32), device=self.device).permute(0, 3, 1, 2)
        with torch.inference_mode():
            return self.discriminator(x).float().reshape(-1).cpu().numpy()

    def predict_masks(
        self, target: np.ndarray, sources: Sequence[np.ndarray], intrinsics: np.ndarray
    ) -> MaskPrediction:
        """MaskNet masks, synthesized views Î_s and the Boolean-masked real/fake pair (Eq. (12),
        Eq. (13) and Eq. (14)) for one snippet: ``target`` and ``sources`` (``sequence_length - 1``
        frames in temporal order, the target being the middle frame) uint8 HxWx3 of one size;
        ``intrinsics`` 3x3 at that size."""
        if not self.config.use_mask or not self._checked_pose_net().with_mask:
            raise MgdepthError(
                f"checkpoint {self.checkpoint} was trained without the MaskNet (use_mask=false); "
                "predict_masks needs a model with masks."
            )
        expected = self.sequence_length - 1
        if len(sources) != expected:
            raise MgdepthError(
                f"predict_masks needs {expected} source frames (sequence_length={self.sequence_length}), "
                f"got {len(sources)}."
            )
        target = as_uint8_image(target, "target")
        srcs = [as_uint8_image(s, f"source {i}") for i, s in enumerate(sources)]
        for i, s in enumerate(srcs):
            if s.shape != target.shape:
                raise MgdepthError(f"source {i} is {s.shape} but the target is {target.shape}; use one size.")
        K = checked_intrinsics(intrinsics)
        hw = (self.height, self.width)
        K_net = resize_checked(K, target.shape[:2], hw, "the intrinsics")
        with torch.inference_mode():
            tgt = self._image_tensor(target)  # (1,3,h,w)
            src = torch.cat([self._image_tensor(s) for s in srcs])  # (S,3,h,w)
            depth = disparity_to_depth(self._disparity(tgt))  # (1,1,h,w)
            poses, masks = self.pose_net(tgt, src[None])
            T = pose_vec_to_mat(poses[0].float(), self.config.rotation_mode)  # (S,4,4)
            S = src.shape[0]
            K_t = torch.as_tensor(K_net, dtype=torch.float32, device=self.device).expand(S, 3, 3)
            grid, _, valid = source_coordinates(depth.expand(S, 1, *hw), T, K_t)  # Eq. (3)
            synth, valid = sample(src, grid), valid.to(src.dtype)
            mask = masks[0][0].float().unsqueeze(1)  # finest scale, (S,1,h,w)
            tgt_rep = tgt.expand(S, 3, *hw)
            # Eq. (13), Eq. (14)
            real_b, fake_b = mask_processing(tgt_rep, synth, mask, "boolean", self.config.theta)
            real_f, _ = mask_processing(tgt_rep, synth, mask, "float", self.config.theta)  # Eq. (16)
            m_b = boolean_mask(mask, self.config.theta)  # Eq. (12)

        def hwc(x: torch.Tensor) -> np.ndarray:
            return x.permute(0, 2, 3, 1).cpu().numpy().astype(np.float32)

        return MaskPrediction(
            target=hwc(tgt)[0],
            sources=hwc(src),
            depth=depth[0, 0].cpu().numpy().astype(np.float32),
            poses=T.double().cpu().numpy(),
            masks=mask[:, 0].cpu().numpy().astype(np.float32),
            boolean_masks=m_b[:, 0].cpu().numpy() > 0.5,
            synthesized=hwc(synth),
            valid=valid[:, 0].cpu().numpy() > 0.5,
            masked_target=hwc(real_b),
            masked_synthesized=hwc(fake_b),
            float_masked_target=hwc(real_f),
            theta=float(self.config.theta),
        )


def load_model(checkpoint: str | Path, device: str | torch.device = "auto") -> DepthPoseModel:
    """Load a run folder (its best checkpoint, else its last), a checkpoint folder or a
    ``.safetensors`` file onto ``device`` ("auto" = CUDA when available, else CPU)."""
    dev = resolve_device(str(device)) if not isinstance(device, torch.device) else device
    resolved = resolve_checkpoint(checkpoint)
    nets, cfg = load_networks(resolved, device=dev)
    return DepthPoseModel(nets, cfg, dev, checkpoint=resolved)

