"""Peers' trained models and ImageNet weights, read without running code and converted to mgdepth's own
checkpoint format: SC-SfMLearner's ``.pth.tar``, monodepth2's ``.pth`` folder, SC-Depth's Lightning
``.ckpt`` and torchvision's ResNet files. Every peer file is opened by :mod:`mgdepth.peers.reader`
(guarded open, bounded size, ``torch.load(weights_only=True)`` with a fixed allowlist of data-only
containers, plain values only) and its tensors are checked against the layout the converter expects
(missing, unexpected and wrongly shaped keys, NaN/Inf) before any of them is used.
"""
