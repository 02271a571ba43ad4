"""mgdepth's Python API, its short public face (the work is in mgdepth.inference.model):

    from mgdepth.api import load_model
    model = load_model("runs/kitti")            # a run folder (best, else last) or a checkpoint
    depth = model.predict_depth(image)          # uint8 HxWx3 -> float32 HxW, depth = 1 / disparity
    poses = model.predict_trajectory(frames)    # (N,4,4) camera-to-world, network scale

docs/inference.md describes every method; the metric ones take the camera height above the road."""

from mgdepth.inference.model import (
    COMBINE_MODES,
    DepthPoseModel,
    LengthTrust,
    MaskPrediction,
    MetricDepth,
    MetricTrajectory,
    chain_relative_poses,
    combine_snippet_transforms,
    load_model,
)  # fmt: skip

__all__ = [
    "COMBINE_MODES", "DepthPoseModel", "LengthTrust", "MaskPrediction", "MetricDepth", "MetricTrajectory",
    "chain_relative_poses", "combine_snippet_transforms", "load_model",
]  # fmt: skip
