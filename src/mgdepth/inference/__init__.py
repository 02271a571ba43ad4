"""Inference: a checkpoint loaded once to predict depth, poses, trajectories and masks (``model``; its
public face is mgdepth.api), photometric pose refinement (``pose_refine``) and ONNX/TorchScript export
(``export``). Never imports training."""
