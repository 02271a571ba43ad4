"""Inference: a checkpoint loaded once to predict depth, poses, trajectories and masks (``model``; its
public face is mgdepth.api), the files predict-depth writes for a frame (``depth_files``), photometric
pose refinement (``pose_refine``) and ONNX/TorchScript export (``export``). Never imports training."""
