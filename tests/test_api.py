"""mgdepth.api: depth at each input's size (arrays, mixed sizes, tensors) equal to the plain network,
relative poses combined from snippets (exact on synthetic trajectories), trajectories chained from
them, MaskNet outputs with Eq. (12)-(14), and the errors for bad checkpoints and inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from mgdepth.api import load_model
from mgdepth.errors import MgdepthError
from mgdepth.geometry import axis_angle_to_matrix, pose_vec_to_mat
from mgdepth.poses.trajectory import chain_relative_poses, combine_snippet_transforms
from tests.helpers import (
    HW,
    build_tiny_networks,
    random_trajectory,
    save_tiny_run,
    smooth_image,
    tiny_model_config,
)


@pytest.fixture(scope="module")
def model(tiny_run):
    return load_model(tiny_run, device="cpu")


@pytest.fixture(scope="module")
def reference(tiny_run):
    """The checkpoint's plain (unfused) networks and config, loaded without mgdepth.api."""
    from mgdepth.checkpoint import load_networks

    return load_networks(tiny_run)


def reference_depth(nets, image: np.ndarray) -> np.ndarray:
    """Depth the slow way: the unfused network of the checkpoint, resized with torch directly."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
    x = F.interpolate(x, size=HW, mode="bilinear", align_corners=False, antialias=True)
    with torch.no_grad():
        disp = nets.depth(x)[0]
    disp = F.interpolate(disp, size=image.shape[:2], mode="bilinear", align_corners=False, antialias=True)
    return (1.0 / disp)[0, 0].numpy()


# --------------------------------------------------------------------------- depth


def test_depth_has_each_inputs_size_and_matches_the_network(model, reference):
    assert (model.height, model.width) == HW and model.device == torch.device("cpu")
    assert model.config.depth_encoder == "resnet18"
    sizes = [(32, 96), (45, 130), (70, 50)]
    images = [smooth_image(hw, i) for i, hw in enumerate(sizes)]
    depths = model.predict_depth(images, batch_size=2)
    assert isinstance(depths, list) and [d.shape for d in depths] == sizes
    assert all(d.dtype == np.float32 and np.isfinite(d).all() for d in depths)
    assert all(0.0999 < d.min() and d.max() < 100.01 for d in depths)
    for image, depth in zip(images, depths, strict=True):
        np.testing.assert_allclose(depth, reference_depth(reference[0], image), rtol=2e-4)
    assert float(depths[0].std()) > 0  # the BN-perturbed net gives structure, not a constant
    single = model.predict_depth(images[1])
    assert isinstance(single, np.ndarray) and single.shape == sizes[1]
    np.testing.assert_allclose(single, depths[1], rtol=1e-5)  # batch of 1 vs 2: float rounding only


def test_tensor_input_equals_uint8_input(model):
    images = [smooth_image((40, 100), 7), smooth_image((40, 100), 8)]
    tensor = torch.from_numpy(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    from_tensor = model.predict_depth(tensor)
    from_arrays = model.predict_depth(images)
    assert [d.shape for d in from_tensor] == [(40, 100)] * 2
    for a, b in zip(from_tensor, from_arrays, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5)
    assert model.predict_depth(tensor[0]).shape == (40, 100)


def test_repeatable_and_independent_of_batch_size(model):
    images = [smooth_image((32, 96), i) for i in range(3)] + [smooth_image((50, 80), 9)]
    one = model.predict_depth(images, batch_size=1)
    three = model.predict_depth(images, batch_size=3)
    again = model.predict_depth(images, batch_size=3)
    for a, b, c in zip(one, three, again, strict=True):
        np.testing.assert_array_equal(b, c)
        np.testing.assert_allclose(a, b, rtol=1e-5)
    # different images give different maps (the comparison above is not vacuous)
    assert np.abs(one[0] - one[1]).max() > 1e-4


def test_bad_depth_inputs_are_refused(model):
    with pytest.raises(MgdepthError, match="uint8 HxWx3"):
        model.predict_depth(np.zeros((32, 96, 3), dtype=np.float32))
    with pytest.raises(MgdepthError, match="image 1 must be a uint8"):
        model.predict_depth([smooth_image((32, 96), 0), np.zeros((32, 96), dtype=np.uint8)])
    with pytest.raises(MgdepthError, match=r"\[0, 1\]"):
        model.predict_depth(torch.full((1, 3, 32, 96), 200.0))
    with pytest.raises(MgdepthError, match="batch_size"):
        model.predict_depth([smooth_image((32, 96), 0)], batch_size=0)


# --------------------------------------------------------------------------- combining snippet poses


def exact_snippets(poses: np.ndarray, length: int) -> np.ndarray:
    """What a perfect PoseNet outputs: T_{c->c+k} = inv(P_{c+k}) P_c, offsets -h..-1, 1..h."""
    half = length // 2
    offsets = [k for k in range(-half, half + 1) if k]
    return np.stack([
        np.stack([np.linalg.inv(poses[c + k]) @ poses[c] for k in offsets])
        for c in range(half, len(poses) - half)
    ])


@pytest.mark.parametrize("length", [3, 5])
@pytest.mark.parametrize("combine", ["average", "forward"])
def test_combining_exact_snippets_recovers_the_trajectory(length, combine):
    poses = random_trajectory(9, seed=length)
    rel = combine_snippet_transforms(exact_snippets(poses, length), combine)
    truth = np.stack([np.linalg.inv(poses[i + 1]) @ poses[i] for i in range(8)])
    assert rel.shape == (8, 4, 4)
    np.testing.assert_allclose(rel, truth, atol=1e-9)
    np.testing.assert_allclose(chain_relative_poses(rel), np.linalg.inv(poses[0]) @ poses, atol=1e-8)


def test_average_is_the_midpoint_of_forward_and_inverted_backward():
    poses = random_trajectory(5, seed=1)
    snippets = exact_snippets(poses, 3)  # centres 1, 2, 3
    # perturb the backward estimate of pair (1, 2): the snippet centred at 2 maps 2 -> 1
    bump = np.eye(4)
    bump[:3, :3] = axis_angle_to_matrix(torch.tensor([0.0, 0.2, 0.0], dtype=torch.float64)).numpy()
    bump[:3, 3] = [0.4, 0.0, 0.0]
    snippets[1, 0] = bump @ snippets[1, 0]
    fwd = snippets[0, 1]  # T_{1->2} from the snippet centred at 1
    bwd = np.linalg.inv(snippets[1, 0])
    forward = combine_snippet_transforms(snippets, "forward")
    average = combine_snippet_transforms(snippets, "average")
    np.testing.assert_allclose(forward[1], fwd, atol=1e-12)
    np.testing.assert_allclose(average[1, :3, 3], 0.5 * (fwd[:3, 3] + bwd[:3, 3]), atol=1e-12)

    def angle(a, b):
        return np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1))

    total = angle(fwd, bwd)
    assert total > 0.1
    assert angle(average[1], fwd) == pytest.approx(total / 2, rel=1e-6)
    assert angle(average[1], bwd) == pytest.approx(total / 2, rel=1e-6)
    # pair (0, 1) has only the backward estimate (no snippet centred at 0): both modes agree
    np.testing.assert_allclose(average[0], forward[0], atol=1e-12)
    with pytest.raises(MgdepthError, match="combine"):
        combine_snippet_transforms(snippets, "median")


# --------------------------------------------------------------------------- poses from the network


def test_relative_poses_trajectory_and_the_network_agree(model, reference):
    frames = [smooth_image((40, 100), 20 + i) for i in range(7)]
    rel = model.predict_relative_poses(frames, batch_size=2)
    assert rel.shape == (6, 4, 4) and rel.dtype == np.float64
    R = rel[:, :3, :3]
    np.testing.assert_allclose(R @ R.transpose(0, 2, 1), np.broadcast_to(np.eye(3), R.shape), atol=1e-6)
    np.testing.assert_array_equal(rel[:, 3], np.broadcast_to([0, 0, 0, 1], (6, 4)))
    assert np.linalg.norm(rel[:, :3, 3], axis=1).min() > 1e-3  # the scaled pose head moves

    traj = model.predict_trajectory(iter(frames), batch_size=4)  # a generator, other batch size
    assert traj.shape == (7, 4, 4)
    np.testing.assert_allclose(traj[0], np.eye(4), atol=0)
    for i in range(6):
        np.testing.assert_allclose(np.linalg.inv(traj[i + 1]) @ traj[i], rel[i], atol=1e-6)

    # the forward estimate of pair (2, 3) is the snippet (1, 2, 3)'s second pose, computed by hand
    nets, cfg = reference
    x = [network_tensor(f)[None] for f in frames[1:4]]
    with torch.no_grad():
        poses, _ = nets.pose(x[1], torch.cat([x[0], x[2]])[None])
    by_hand = pose_vec_to_mat(poses[0, 1].double(), cfg.rotation_mode).numpy()
    forward = model.predict_relative_poses(frames, combine="forward")
    np.testing.assert_allclose(forward[2], by_hand, atol=1e-5)
    snippets = model.predict_snippet_poses(frames, batch_size=3)  # PoseNet's raw per-snippet output
    assert snippets.shape == (5, 2, 4, 4)
    np.testing.assert_allclose(snippets[1, 1], by_hand, atol=1e-5)  # snippet (1, 2, 3): target 2 -> 3
    assert np.abs(forward - rel).max() > 1e-6  # averaging changes the interior pairs


def test_pose_input_errors(model):
    with pytest.raises(MgdepthError, match="at least sequence_length=3"):
        model.predict_relative_poses([smooth_image(HW, 0), smooth_image(HW, 1)])
    with pytest.raises(MgdepthError, match="frame 2 is 90x30"):
        model.predict_trajectory([smooth_image(HW, 0), smooth_image(HW, 1), smooth_image((30, 90), 2)])
    with pytest.raises(MgdepthError, match="combine"):
        model.predict_relative_poses([smooth_image(HW, i) for i in range(3)], combine="mean")


# --------------------------------------------------------------------------- masks


def test_predict_masks_follows_eq_12_to_14(model):
    target, sources = smooth_image((40, 100), 1), [smooth_image((40, 100), 0), smooth_image((40, 100), 2)]
    K = np.array([[60.0, 0, 49.5], [0, 60.0, 19.5], [0, 0, 1]])
    out = model.predict_masks(target, sources, K)
    h, w = HW
    assert out.masks.shape == (2, h, w) and out.synthesized.shape == (2, h, w, 3)
    assert out.target.shape == (h, w, 3) and out.depth.shape == (h, w) and out.poses.shape == (2, 4, 4)
    assert ((out.masks > 0) & (out.masks < 1)).all()
    np.testing.assert_array_equal(out.boolean_masks, out.masks > model.config.theta)  # Eq. (12)
    m_b = out.boolean_masks[..., None].astype(np.float32)
    np.testing.assert_allclose(out.masked_target, m_b * out.target[None], atol=1e-6)  # Eq. (13)
    np.testing.assert_allclose(out.masked_synthesized, m_b * out.synthesized, atol=1e-6)  # Eq. (14)
    np.testing.assert_allclose(out.float_masked_target, out.masks[..., None] * out.target[None], atol=1e-6)
    assert out.synthesized.min() >= 0 and out.synthesized.max() <= 1
    np.testing.assert_allclose(out.depth, model.predict_depth(network_tensor(target)), rtol=1e-5)
    with pytest.raises(MgdepthError, match="3x3"):
        model.predict_masks(target, sources, np.array([60.0, 60.0, 49.5, 19.5]))
    with pytest.raises(MgdepthError, match="needs 2 source frames"):
        model.predict_masks(target, sources[:1], K)


def network_tensor(image: np.ndarray) -> torch.Tensor:
    """(3,h,w) float image at the network size, resized as the API does."""
    x = torch.from_numpy(image).permute(2, 0, 1)[None].float() / 255.0
    return F.interpolate(x, size=HW, mode="bilinear", align_corners=False, antialias=True)[0]


def test_predict_masks_needs_a_masknet(tmp_path):
    cfg = tiny_model_config(use_mask=False, mask_processing="none")
    model = load_model(save_tiny_run(tmp_path / "nomask", cfg), device="cpu")
    with pytest.raises(MgdepthError, match="without the MaskNet"):
        model.predict_masks(smooth_image(HW, 0), [smooth_image(HW, 1), smooth_image(HW, 2)], np.eye(3))


# --------------------------------------------------------------------------- checkpoints


def test_checkpoint_of_another_architecture_is_refused(tmp_path):
    from mgdepth.checkpoint import Progress, save_checkpoint

    nets = build_tiny_networks(tiny_model_config())  # resnet18 tensors ...
    folder = tmp_path / "mixed"
    cfg50 = tiny_model_config(depth_encoder="resnet50")
    save_checkpoint(folder, nets, cfg50, Progress())  # ... resnet50 config
    with pytest.raises(MgdepthError) as err:
        load_model(folder, device="cpu")
    message = str(err.value)
    assert str(folder) in message and "wrongly shaped" in message and "resnet50" in message
    with pytest.raises(MgdepthError, match="does not exist"):
        load_model(tmp_path / "nowhere")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(MgdepthError, match="is not a checkpoint"):
        load_model(tmp_path / "notes.txt")
