"""Camera geometry: intrinsics, pose parameterisation, projection (Eq. (3)) and inverse warping.

Pixel convention (used everywhere in mgdepth): pixel (u, v) has its centre at integer coordinates,
so an image of width W spans [-0.5, W - 0.5]. Sampling uses ``grid_sample(align_corners=False)``
with the matching normalisation ``x_n = (2u + 1) / W - 1``; resizing maps ``u' = (u + 0.5) s - 0.5``.
That is the pair that agrees exactly (SC-SfMLearner mixes ``align_corners=True`` normalisation with
the other, shifting every warp by half a pixel).

All torch functions are batched (B leading), differentiable, and run in the input's dtype/device.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

# Intrinsics in numpy (resize, crop, flip) are mgdepth.camera.intrinsics; the batched torch scaling is here.


def disparity_to_depth(disparity):
    """Depth from DepthNet's disparity: ``1 / disparity`` (tensors or arrays; relative scale). The one
    place the network's output becomes depth."""
    return 1.0 / disparity


def scale_intrinsics_torch(K: torch.Tensor, scale: float) -> torch.Tensor:
    """Batched intrinsics (B,3,3) for an image downsampled by ``scale`` (e.g. 0.5 per pyramid level)."""
    K = K.clone()
    K[:, 0, 0] = K[:, 0, 0] * scale
    K[:, 1, 1] = K[:, 1, 1] * scale
    K[:, 0, 1] = K[:, 0, 1] * scale
    K[:, 0, 2] = (K[:, 0, 2] + 0.5) * scale - 0.5
    K[:, 1, 2] = (K[:, 1, 2] + 0.5) * scale - 0.5
    return K


# --------------------------------------------------------------------------- pose parameterisation


def _skew(w: torch.Tensor) -> torch.Tensor:
    zero = torch.zeros_like(w[..., 0])
    return torch.stack(
        [zero, -w[..., 2], w[..., 1], w[..., 2], zero, -w[..., 0], -w[..., 1], w[..., 0], zero], dim=-1
    ).reshape(*w.shape[:-1], 3, 3)


def axis_angle_to_matrix(w: torch.Tensor) -> torch.Tensor:
    """Rodrigues: (..., 3) rotation vectors -> (..., 3, 3). Stable near zero (Taylor terms)."""
    theta2 = (w * w).sum(-1, keepdim=True).unsqueeze(-1)
    theta = torch.sqrt(theta2.clamp_min(1e-12))
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    S = _skew(w)
    eye = torch.eye(3, dtype=w.dtype, device=w.device).expand_as(S)
    return eye + a * S + b * (S @ S)


def matrix_to_axis_angle(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`axis_angle_to_matrix` for rotation angles in [0, pi)."""
    cos = ((R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1) / 2).clamp(-1.0, 1.0)
    theta = torch.acos(cos)
    v = torch.stack(
        [R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], -1
    )
    sin = torch.sin(theta)
    scale = torch.where(theta < 1e-4, 0.5 + theta**2 / 12, theta / (2 * sin.clamp_min(1e-12)))
    return v * scale.unsqueeze(-1)


def euler_to_matrix(angles: torch.Tensor) -> torch.Tensor:
    """SfMLearner's Euler convention: angles (rx, ry, rz), R = Rx @ Ry @ Rz."""
    rx, ry, rz = angles.unbind(-1)
    one, zero = torch.ones_like(rx), torch.zeros_like(rx)
    cx, sx, cy, sy, cz, sz = rx.cos(), rx.sin(), ry.cos(), ry.sin(), rz.cos(), rz.sin()
    Rx = torch.stack([one, zero, zero, zero, cx, -sx, zero, sx, cx], -1).reshape(*rx.shape, 3, 3)
    Ry = torch.stack([cy, zero, sy, zero, one, zero, -sy, zero, cy], -1).reshape(*rx.shape, 3, 3)
    Rz = torch.stack([cz, -sz, zero, sz, cz, zero, zero, zero, one], -1).reshape(*rx.shape, 3, 3)
    return Rx @ Ry @ Rz


def matrix_to_euler(R: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`euler_to_matrix` (R = Rx Ry Rz) for |ry| < pi/2."""
    ry = torch.asin(R[..., 0, 2].clamp(-1.0, 1.0))
    rx = torch.atan2(-R[..., 1, 2], R[..., 2, 2])
    rz = torch.atan2(-R[..., 0, 1], R[..., 0, 0])
    return torch.stack([rx, ry, rz], -1)


def pose_vec_to_mat(vec: torch.Tensor, rotation_mode: str = "euler") -> torch.Tensor:
    """6-DoF vector (tx, ty, tz, r1, r2, r3) -> (..., 4, 4) rigid transform."""
    t, r = vec[..., :3], vec[..., 3:]
    if rotation_mode == "euler":
        R = euler_to_matrix(r)
    elif rotation_mode == "axisangle":
        R = axis_angle_to_matrix(r)
    else:
        raise ValueError(f"rotation_mode must be 'euler' or 'axisangle', got {rotation_mode!r}")
    T = torch.zeros(*vec.shape[:-1], 4, 4, dtype=vec.dtype, device=vec.device)
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1
    return T


def mat_to_pose_vec(T: torch.Tensor, rotation_mode: str = "euler") -> torch.Tensor:
    """Inverse of :func:`pose_vec_to_mat`."""
    R = T[..., :3, :3]
    if rotation_mode == "euler":
        r = matrix_to_euler(R)
    elif rotation_mode == "axisangle":
        r = matrix_to_axis_angle(R)
    else:
        raise ValueError(f"rotation_mode must be 'euler' or 'axisangle', got {rotation_mode!r}")
    return torch.cat([T[..., :3, 3], r], -1)


def invert_pose(T: torch.Tensor) -> torch.Tensor:
    """Inverse of a rigid transform (..., 4, 4) using R^T (exact, no general matrix inverse)."""
    R = T[..., :3, :3]
    t = T[..., :3, 3:]
    Rt = R.transpose(-1, -2)
    out = torch.zeros_like(T)
    out[..., :3, :3] = Rt
    out[..., :3, 3:] = -Rt @ t
    out[..., 3, 3] = 1
    return out


# --------------------------------------------------------------------------- projection and warping


def pixel_grid(height: int, width: int, dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    """Homogeneous pixel coordinates (3, H*W): rows u, v, 1 at integer pixel centres."""
    v, u = torch.meshgrid(
        torch.arange(height, dtype=dtype, device=device),
        torch.arange(width, dtype=dtype, device=device),
        indexing="ij",
    )
    return torch.stack([u.reshape(-1), v.reshape(-1), torch.ones_like(u).reshape(-1)], 0)


def backproject(depth: torch.Tensor, K_inv: torch.Tensor) -> torch.Tensor:
    """Depth (B,1,H,W) -> camera points (B,3,H*W): X = D(p) K^-1 p  (the right half of Eq. (3))."""
    B, _, H, W = depth.shape
    pix = pixel_grid(H, W, depth.dtype, depth.device)
    rays = K_inv.to(depth.dtype) @ pix  # (B,3,HW)
    return rays * depth.reshape(B, 1, H * W)


def transform_points(points: torch.Tensor, T: torch.Tensor) -> torch.Tensor:
    """Apply (B,4,4) rigid transforms to (B,3,N) points."""
    return T[:, :3, :3].to(points.dtype) @ points + T[:, :3, 3:].to(points.dtype)


def project(points: torch.Tensor, K: torch.Tensor, eps: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
    """Camera points (B,3,N) -> pixel coordinates (B,2,N) and depth z (B,1,N) (the K of Eq. (3))."""
    cam = K.to(points.dtype) @ points
    z = cam[:, 2:3]
    uv = cam[:, :2] / z.clamp_min(eps)
    return uv, z


def pixels_to_grid(uv: torch.Tensor, height: int, width: int) -> torch.Tensor:
    """Pixel coordinates (B,2,H*W) -> grid_sample grid (B,H,W,2) for align_corners=False."""
    B = uv.shape[0]
    x = (2 * uv[:, 0] + 1) / width - 1
    y = (2 * uv[:, 1] + 1) / height - 1
    return torch.stack([x, y], -1).reshape(B, height, width, 2)


def sample(image: torch.Tensor, grid: torch.Tensor) -> torch.Tensor:
    """Bilinear sampling with zeros outside, using the project's align_corners=False convention."""
    return F.grid_sample(
        image, grid.to(image.dtype), mode="bilinear", padding_mode="zeros", align_corners=False
    )


def half_pixel_shift(image: torch.Tensor) -> torch.Tensor:
    """(N,C,H,W) image bilinearly resampled half a pixel right and down (the mean of each 2x2
    neighbourhood, the last row and column repeated): a view with a warp's blur and no reconstruction
    error, the probe of a discriminator that tells images apart by resampling."""
    return F.avg_pool2d(F.pad(image, (0, 1, 0, 1), mode="replicate"), 2, stride=1)


def source_coordinates(
    depth_t: torch.Tensor, T_t2s: torch.Tensor, K: torch.Tensor, K_inv: torch.Tensor | None = None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Eq. (3): p_s ~ K T_{t->s} D_t(p_t) K^-1 p_t for every target pixel.

    Returns the sampling grid (B,H,W,2), the depth of each target point seen from the source camera
    (B,1,H,W) and a validity mask (B,1,H,W): inside the source image (between its outermost pixel
    centres) and in front of the camera.
    Geometry runs in float32 at least, so bf16/fp16 autocast cannot degrade the projection.
    """
    B, _, H, W = depth_t.shape
    compute = torch.promote_types(depth_t.dtype, torch.float32)
    if K_inv is None:
        K_inv = torch.linalg.inv(K.to(compute))
    pts = backproject(depth_t.to(compute), K_inv.to(compute))
    pts_s = transform_points(pts, T_t2s.to(compute))
    uv, z = project(pts_s, K.to(compute))
    u, v = uv[:, 0], uv[:, 1]
    # Valid only where all four bilinear neighbours are real pixels: in the outer half pixel the
    # zero padding would blend into the sample. The small tolerance absorbs round-off at the border.
    tol = 1e-3
    inside = (u >= -tol) & (u <= W - 1 + tol) & (v >= -tol) & (v <= H - 1 + tol) & (z[:, 0] > 1e-3)
    grid = pixels_to_grid(uv, H, W)
    return grid, z.reshape(B, 1, H, W), inside.reshape(B, 1, H, W).to(compute)


def inverse_warp(
    source: torch.Tensor, depth_t: torch.Tensor, T_t2s: torch.Tensor, K: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Synthesise the target view Î_s from a source image (view reconstruction, Eq. (3)).

    Returns the warped image (B,C,H,W) and the validity mask (B,1,H,W).
    """
    grid, _, valid = source_coordinates(depth_t, T_t2s, K)
    return sample(source, grid).to(source.dtype), valid.to(source.dtype)


def depth_consistency_pair(
    depth_t: torch.Tensor,
    depth_s: torch.Tensor,
    T_t2s: torch.Tensor,
    K: torch.Tensor,
    coords: tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The two depth maps compared by the scale-consistency loss, Eq. (6) and Eq. (7).

    ``D^t_s`` (Eq. (7)): target depth moved into the source frame — the z of each target point in the
    source camera, on the target pixel grid. ``D̂^s_s``: the source depth map sampled at the pixels those
    points project to. Both live on the target grid, so they are compared pixel by pixel.
    ``coords`` reuses the output of :func:`source_coordinates` when the caller already has it.
    Returns (D^t_s, D̂^s_s, valid), each (B,1,H,W).
    """
    grid, z_t_in_s, valid = coords if coords is not None else source_coordinates(depth_t, T_t2s, K)
    warped_source_depth = sample(depth_s.to(z_t_in_s.dtype), grid)
    valid = valid * (warped_source_depth > 1e-3).to(valid.dtype)
    return z_t_in_s, warped_source_depth, valid
