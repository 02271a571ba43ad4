"""Metres from a relative model: the road-plane scale from a known camera height (``road_plane``), the
metric trajectory's translation lengths (``trajectory``), the parallax scale of a video
(``parallax``), the per-frame scale policy (``policy``) and coloured point clouds (``pointcloud``)."""
