"""The learning diagnostics: class maps, depth per class, MaskNet coverage, discriminator shortcut."""

import numpy as np
import pytest
import torch

from mgdepth import losses
from mgdepth.config import resolve_config
from mgdepth.data.classes import CAR, GROUND, MOVING_CAR, OBJECT, SKY, group_masks, read_class_map
from mgdepth.data.prepared import load_scene
from mgdepth.data.world import render_sequence, render_world_dataset
from mgdepth.errors import MgdepthError
from mgdepth.evaluation.depth_classes import evaluate_depth_by_class
from mgdepth.evaluation.mask_coverage import PixelCategories, mask_coverage, pixel_categories
from mgdepth.train.step import GeneratorOutput, discriminator_accuracy


def test_world_writes_a_class_map_that_agrees_with_depth_and_motion(tmp_path):
    render_world_dataset(tmp_path, 32, 96, train_scenes=1, val_scenes=0, test_scenes=0,
                         frames_per_scene=4, progress=False)
    scene = load_scene(tmp_path / "world_train_000")
    assert all(p is not None for p in scene.class_paths)
    seq = render_sequence(5, 30, 64, 224)
    for frame in (0, 15, 29):
        r = seq.render(frame)
        assert ((r.classes == SKY) == (r.depth == 0)).all()  # sky is exactly the pixels without depth
        assert ((r.classes == MOVING_CAR) == r.moving).all()
    cls = read_class_map(scene.class_paths[2], (32, 96))
    assert cls.dtype == np.uint8 and cls.shape == (32, 96) and set(np.unique(cls)) <= set(range(6))
    assert (cls == GROUND).any()


def test_depth_per_class_matches_a_hand_computed_case():
    gt = np.array([[10.0, 20.0], [40.0, 0.0]])  # 0 = invalid
    pred = np.array([[1.0, 1.0], [4.0, 9.0]])  # median scale: median(10,20,40)=20 / median(1,1,4)=1
    classes = np.array([[CAR, GROUND], [OBJECT, MOVING_CAR]])
    out = evaluate_depth_by_class([pred], [gt], [classes])
    # scaled prediction 20, 20, 80: car (gt 10) |10-20|/10 = 1; ground (gt 20) 0; object (gt 40) 1
    # the moving car's pixel has no ground truth, so "car" is the parked one alone
    assert out["car"]["abs_rel"] == pytest.approx(1.0) and out["car"]["n_pixels"] == 1
    assert out["parked car"]["abs_rel"] == pytest.approx(1.0) and out["parked car"]["n_pixels"] == 1
    assert "moving car" not in out
    assert out["ground"]["abs_rel"] == pytest.approx(0.0)
    assert out["pole/tree/other"]["abs_rel"] == pytest.approx(1.0)
    assert out["objects"]["abs_rel"] == pytest.approx(1.0) and out["objects"]["n_pixels"] == 2
    assert "building" not in out  # no valid pixel of that class
    # pooled over images, every pixel weighs the same
    two = evaluate_depth_by_class([pred, pred * 3], [gt, gt], [classes, classes])
    assert two["objects"]["n_pixels"] == 4 and two["objects"]["abs_rel"] == pytest.approx(1.0)
    masks = group_masks(classes)
    assert masks["car"].sum() == 2 and masks["objects"].sum() == 3
    assert masks["parked car"].sum() == 1 and masks["moving car"].sum() == 1  # "car" holds both


def test_depth_per_distance_matches_a_hand_computed_case():
    from mgdepth.evaluation.depth_classes import evaluate_depth_by_distance

    gt = np.array([[3.0, 8.0, 12.0], [30.0, 90.0, 0.0]])  # 90 m is beyond the 80 m cap, 0 invalid
    pred = np.array([[6.0, 8.0, 12.0], [15.0, 1.0, 5.0]])  # median(3,8,12,30)=10 / median(6,8,12,15)=10
    out = evaluate_depth_by_distance([pred], [gt], edges=(0, 5, 10, 20, 40))
    # scale 1: 0-5 m predicted 6 for 3 (twice too far), 20-40 m 15 for 30 (half); 5-20 m exact
    assert list(out) == ["0-5 m", "5-10 m", "10-20 m", "20-40 m"]
    assert out["0-5 m"]["abs_rel"] == pytest.approx(1.0)
    assert out["0-5 m"]["median_ratio"] == pytest.approx(2.0)
    assert out["5-10 m"]["abs_rel"] == pytest.approx(0.0)
    assert out["10-20 m"]["median_ratio"] == pytest.approx(1.0)
    assert out["20-40 m"]["median_ratio"] == pytest.approx(0.5) and out["20-40 m"]["n_pixels"] == 1
    empty = evaluate_depth_by_distance([pred], [gt], edges=(40, 60))  # only the capped 90 m pixel is there
    assert empty == {}
    with pytest.raises(MgdepthError, match="rise"):
        evaluate_depth_by_distance([pred], [gt], edges=(10, 5))


def _street_with_objects():
    """A wall 20 m away; a car (10 m, 4x6 px), a pole (8 m, 6x2 px), a far car (18 m, contrast 1.11
    below the 1.25 threshold) and a 2-px speck of car that is too small to count."""
    gt = np.full((24, 40), 20.0)
    cls = np.full((24, 40), GROUND)
    gt[10:14, 4:10], cls[10:14, 4:10] = 10.0, CAR
    gt[8:14, 20:22], cls[8:14, 20:22] = 8.0, OBJECT
    gt[10:14, 30:36], cls[10:14, 30:36] = 18.0, CAR
    gt[2, 2:4], cls[2, 2:4] = 10.0, CAR
    gt[0:2, :], cls[0:2, :] = 0.0, SKY  # no depth: never part of a ring
    return gt, cls


def test_object_contrast_scores_each_instance_against_its_surround():
    from mgdepth.evaluation.object_contrast import evaluate_object_contrast, object_instances

    gt, cls = _street_with_objects()
    assert [int(m.sum()) for m in object_instances(cls, (CAR,), min_pixels=1)] == [24, 24, 2]
    exact = evaluate_object_contrast([gt * 0.1], [gt], [cls])  # any scale: contrast is a ratio
    assert exact["parked car"]["n_objects"] == 1  # the far car (1.11) and the speck (2 px) do not count
    assert exact["parked car"]["true_contrast"] == pytest.approx(2.0)
    assert exact["parked car"]["recovered"] == pytest.approx(1.0) and exact["parked car"]["visible"] == 1.0
    assert exact["pole/tree/other"]["true_contrast"] == pytest.approx(2.5)
    assert "moving car" not in exact
    blurred = evaluate_object_contrast([np.full_like(gt, 5.0)], [gt], [cls])
    car = blurred["parked car"]
    assert car["recovered"] == pytest.approx(0.0) and car["visible"] == 0.0
    half = gt.copy()
    half[10:14, 4:10] = 20.0 / 2**0.45  # 0.45 of the car's log-depth step: just not visible
    half[8:14, 20:22] = 20.0 / 2.5**0.55  # 0.55 of the pole's: visible
    out = evaluate_object_contrast([half], [gt], [cls])
    assert out["parked car"]["recovered"] == pytest.approx(0.45) and out["parked car"]["visible"] == 0.0
    pole = out["pole/tree/other"]
    assert pole["recovered"] == pytest.approx(0.55) and pole["visible"] == 1.0
    behind = gt.copy()
    behind[10:14, 4:10] = 40.0  # predicted behind the wall: a negative step
    assert evaluate_object_contrast([behind], [gt], [cls])["parked car"]["recovered"] == pytest.approx(-1.0)
    with pytest.raises(MgdepthError, match="differ"):
        evaluate_object_contrast([gt], [gt], [])


def test_pixel_categories_of_a_sideways_move_in_front_of_a_wall():
    H, W, f = 20, 60, 100.0
    K = np.array([[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]])
    wall = np.full((H, W), 10.0)
    T = np.eye(4)
    T[0, 3] = -1.0  # the source camera 1 m to the right: target points shift 10 px left
    depth_s = wall.copy()
    depth_s[:, 30:40] = 2.0  # something near in the source covers the wall there
    moving = np.zeros((H, W), bool)
    moving[:2] = True
    cats = pixel_categories(wall, depth_s, T, K, moving)
    u_src = np.arange(W) - 10.0
    out = (u_src < 0)[None].repeat(H, 0) & ~moving
    assert (cats.out_of_view == out).all()
    hidden = ((u_src >= 30) & (u_src < 40))[None].repeat(H, 0) & ~moving
    assert (cats.occluded == hidden).all()
    assert (cats.moving == moving).all()
    assert (cats.visible_static == ~(out | hidden | moving)).all()


def test_mask_coverage_of_a_known_mask():
    shape = (4, 4)
    z = np.zeros(shape, bool)
    out = z.copy()
    out[:, 0] = True  # 4 pixels
    occ = z.copy()
    occ[0, 1:3] = True  # 2 pixels
    mov = z.copy()
    mov[3, 3] = True
    vis = ~(out | occ | mov)
    mask = np.ones(shape)
    mask[:3, 0] = 0.1  # 3 of 4 out-of-view masked
    mask[0, 1] = 0.9  # M <= theta counts as masked (Eq. 12)
    mask[1, 1] = 0.5  # one visible static pixel dropped
    cov = mask_coverage([mask], [PixelCategories(out, occ, mov, vis)], theta=0.9)
    assert cov["out_of_view"] == {"n_pixels": 4, "masked": 0.75}
    assert cov["occluded"]["masked"] == 0.5
    assert cov["moving"]["masked"] == 0.0
    assert cov["visible_static"]["n_pixels"] == 9 and cov["visible_static"]["kept"] == pytest.approx(8 / 9)


class _BorderDetector(torch.nn.Module):
    """Says "real" exactly when the left column is not black: a pure border shortcut."""

    def forward(self, x):
        return (x[:, :, :, 0].abs().sum((1, 2)) > 0).float() * 2 - 1


def test_discriminator_shortcut_shows_as_the_gap_with_the_border_removed():
    B, S, H, W = 2, 2, 8, 8
    tgt = torch.rand(B, 3, H, W) + 0.1
    synth = tgt[:, None].repeat(1, S, 1, 1, 1).clone()
    valid = torch.ones(B, S, 1, H, W)
    valid[..., 0] = 0  # the warp leaves the left column undefined ...
    synth = synth * valid  # ... and black
    out = GeneratorOutput([torch.ones(B, 1, H, W)], torch.zeros(B, S, 6), None, synth, valid)
    cfg = resolve_config("basic+scale+gan")  # Eq. (11): the images as they are
    acc = discriminator_accuracy(_BorderDetector(), out, {"tgt": tgt}, cfg)
    assert acc["d_acc"] == 1.0 and acc["d_acc_no_border"] == 0.5
    # with the border zeroed in both inputs as well, the shortcut is gone in training too
    cfg_v = resolve_config("basic+scale+gan", ["disc_valid_mask=true"])
    acc_v = discriminator_accuracy(_BorderDetector(), out, {"tgt": tgt}, cfg_v)
    assert acc_v["d_acc"] == 0.5


def test_real_fake_auc_against_hand_counted_pairs():
    from mgdepth.evaluation.separability import real_fake_auc

    # real 3 beats both fakes, 1 beats 0 only, 2 beats 0 and ties 2 (a half): 4.5 of 6 pairs
    assert real_fake_auc([3.0, 1.0, 2.0], [0.0, 2.0]) == pytest.approx(4.5 / 6)
    assert real_fake_auc(np.ones((2, 2)), np.ones(3)) == 0.5  # all tied: no separation
    assert real_fake_auc([1.0, 2.0], [-1.0, 0.5]) == 1.0 and real_fake_auc([-1.0], [0.0]) == 0.0
    assert np.isnan(real_fake_auc([], [1.0]))


class _BorderRanker(torch.nn.Module):
    """Calls every input real (logit > 0), but scores inputs with a defined left column higher: a border
    shortcut that accuracy at logit 0 cannot see."""

    def forward(self, x):
        return 1.0 + (x[:, :, :, 0].abs().sum((1, 2)) > 0).float()


def test_a_border_shortcut_of_a_discriminator_that_calls_everything_real_shows_in_the_auc():
    B, S, H, W = 2, 2, 8, 8
    tgt = torch.rand(B, 3, H, W) + 0.1
    valid = torch.ones(B, S, 1, H, W)
    valid[..., 0] = 0
    synth = tgt[:, None].repeat(1, S, 1, 1, 1) * valid
    out = GeneratorOutput([torch.ones(B, 1, H, W)], torch.zeros(B, S, 6), None, synth, valid)
    acc = discriminator_accuracy(_BorderRanker(), out, {"tgt": tgt}, resolve_config("basic+scale+gan"))
    assert acc["d_acc"] == 0.5 and acc["d_acc_no_border"] == 0.5  # accuracy: no gap ...
    assert acc["d_auc"] == 1.0 and acc["d_auc_no_border"] == 0.5  # ... the AUC: the whole shortcut
    assert acc["d_auc_shifted"] == 1.0  # exact but blurred reals have no border: ranked above the fakes


class _BlurDetector(torch.nn.Module):
    """Says "real" exactly when the image is sharp (strong pixel-to-pixel differences inside it): a
    discriminator that tells images apart by the warp's bilinear blur, not by reconstruction."""

    def __init__(self, threshold: float):
        super().__init__()
        self.threshold = threshold

    def forward(self, x):
        inner = x[:, :, 1:-2, 1:-2]
        detail = (inner[..., :, 1:] - inner[..., :, :-1]).abs().mean((1, 2, 3))
        return (detail > self.threshold).float() * 2 - 1


def test_a_resampling_shortcut_shows_in_shifted_reals():
    from mgdepth.geometry import sample

    B, S, H, W = 2, 2, 12, 16
    tgt = torch.rand(B, 3, H, W, generator=torch.Generator().manual_seed(0))
    rows, cols = torch.arange(H, dtype=torch.float32), torch.arange(W, dtype=torch.float32)
    v, u = torch.meshgrid(rows, cols, indexing="ij")

    def grid_at(du, dv):
        uv = torch.stack([u + du, v + dv], -1)[None].expand(B * S, -1, -1, -1)
        return (2 * uv + 1) / torch.tensor([W, H]) - 1

    # the synthesised view of a warp by (2.4, 0.3) px: the target's content, interpolated as that warp does
    real_blurred = sample(tgt.repeat_interleave(S, 0), grid_at(0.4, 0.3))
    synth = real_blurred.reshape(B, S, 3, H, W)
    valid = torch.ones(B, S, 1, H, W)
    out = GeneratorOutput([torch.ones(B, 1, H, W)], torch.zeros(B, S, 6), None, synth, valid)
    sharp = float((tgt[..., :, 1:] - tgt[..., :, :-1]).abs().mean())
    blurred = float((synth[..., :, 1:] - synth[..., :, :-1]).abs().mean())
    detector = _BlurDetector(0.5 * (sharp + blurred))
    cfg = resolve_config("basic+scale+gan")
    acc = discriminator_accuracy(detector, out, {"tgt": tgt}, cfg)
    assert acc["d_acc"] == 1.0 and acc["d_acc_no_border"] == 1.0  # no border, still perfect ...
    assert acc["d_shifted_real"] == 0.0  # ... because it calls a blurred real fake
    assert acc["d_auc_shifted"] <= 0.5  # and does not rank an exact reconstruction above a fake


def test_out_of_view_pixels_take_the_largest_error_and_masknet_equilibrium_is_below_theta():
    error = torch.full((1, 1, 2, 3), 0.1)
    valid = torch.tensor([[[[1.0, 1.0, 0.0], [1.0, 0.0, 1.0]]]])
    filled = losses.out_of_view_error(error, valid)
    assert torch.equal(filled, torch.where(valid > 0, error, torch.ones_like(error)))
    # minimising alpha1 M e + beta BCE(M, 1) per pixel gives M = beta / (alpha1 e): 0.3 where e = 1
    cfg = resolve_config("bmp")
    m = torch.full((1,), 0.5, requires_grad=True)
    opt = torch.optim.SGD([m], lr=0.05)
    for _ in range(3000):
        opt.zero_grad()
        loss = cfg.alpha1 * m * 1.0 + cfg.beta * losses.mask_regularization(m)
        loss.backward()
        opt.step()
    assert float(m.detach()) == pytest.approx(cfg.beta / cfg.alpha1, abs=0.02)
    assert float(m.detach()) < cfg.theta


def test_first_order_smoothness_and_the_sc_sfmlearner_preset():
    ramp = torch.linspace(1, 2, 16).repeat(1, 1, 16, 1)
    img = torch.zeros(1, 3, 16, 16)
    assert float(losses.smoothness_loss(ramp, img, order=2)) < 1e-6
    assert float(losses.smoothness_loss(ramp, img, order=1)) > 1e-3  # a ramp has a first derivative
    cfg = resolve_config("sc-sfmlearner")
    assert (cfg.num_scales, cfg.smooth_order, cfg.alpha2, cfg.phi) == (1, 1, 0.1, 0.5)
    assert cfg.use_scale and not cfg.use_gan and not cfg.use_mask and cfg.rec_valid_mask == "always"
    assert (cfg.pose_encoder, cfg.photometric_space) == ("resnet18", "normalized")


def test_per_pixel_minimum_takes_the_best_source_and_never_an_out_of_view_one():
    from mgdepth.train.step import _per_pixel_minimum

    B, S, h, w = 1, 2, 2, 2
    error = torch.tensor([[[[0.2, 0.5], [0.1, 0.9]]], [[[0.4, 0.3], [0.0, 0.8]]]])  # (B*S,1,h,w)
    valid = torch.ones_like(error)
    valid[1, 0, 1, 0] = 0  # source 2 cannot see pixel (1,0), whose error there (0.0) is meaningless
    mask = torch.stack([torch.full((1, h, w), 0.7), torch.full((1, h, w), 0.9)])
    best, picked, _ = _per_pixel_minimum(error, valid, mask, None, B, S)
    assert torch.allclose(best, torch.tensor([[[[0.2, 0.3], [0.1, 0.8]]]]))
    assert torch.allclose(picked, torch.tensor([[[[0.7, 0.9], [0.7, 0.9]]]]))


def test_bidirectional_loss_supervises_the_source_depth():
    from mgdepth.geometry import mat_to_pose_vec
    from mgdepth.train.step import _generator_terms
    from tests.plane_scene import two_views

    v = two_views(48, 64)
    tgt, srcs, K = v["img_t"].float(), v["img_s"][:, None].float(), v["K"].float()
    pose = mat_to_pose_vec(v["T_t2s"].float())[:, None]  # (B,S,6)

    def rec(bidirectional: bool, source_depth_factor: float) -> float:
        disp = torch.cat([1 / v["depth_t"], 1 / (v["depth_s"] * source_depth_factor)]).float()
        # one way: Eq. (6) needs the source depth too, but the photometric term does not see it
        overrides = [f"bidirectional={bidirectional}", f"use_scale={not bidirectional}",
                     "photometric_space=unit"]
        cfg = resolve_config("sc-sfmlearner", overrides)
        return float(_generator_terms(tgt, srcs, K, [disp], pose, None, cfg, cfg.auto_mask).terms["rec"])

    exact = rec(True, 1.0)
    assert exact < 0.02  # both directions reconstruct with the true depths
    assert rec(True, 3.0) > 2 * exact  # a wrong source depth now costs photometric error ...
    assert rec(False, 3.0) == pytest.approx(rec(False, 1.0))  # ... which the one-way loss never sees


def test_eval_depth_breaks_depth_down_by_class_beside_the_baselines(tmp_path):
    import json

    from mgdepth import cli
    from mgdepth.assets import shipped_checkpoint

    render_world_dataset(tmp_path / "w", 64, 224, train_scenes=1, val_scenes=0, test_scenes=1,
                         frames_per_scene=4, progress=False)
    out = tmp_path / "e.json"
    argv = ["eval-depth", "--checkpoint", str(shipped_checkpoint()), "--data", str(tmp_path / "w"),
            "--protocol", "generic", "--json", str(out), "--device", "cpu"]
    assert cli.main(argv) == 0
    by_class = json.loads(out.read_text())["by_class"]
    assert set(by_class) == {"model", "constant", "layout"}
    assert "ground" in by_class["model"] and by_class["model"]["ground"]["n_pixels"] > 0
    # the baselines are scored on exactly the model's pixels
    for group, metrics in by_class["model"].items():
        assert by_class["constant"][group]["n_pixels"] == metrics["n_pixels"]
    by_distance = json.loads(out.read_text())["by_distance"]
    assert set(by_distance) == {"model", "constant", "layout"} and "5-10 m" in by_distance["model"]
    pixels = sum(m["n_pixels"] for m in by_distance["model"].values())
    # the bands cover every valid pixel once, as the disjoint classes do
    disjoint = ("ground", "building", "car", "pole/tree/other")
    assert pixels == sum(by_class["model"][g]["n_pixels"] for g in disjoint if g in by_class["model"])
    contrast = json.loads(out.read_text())["object_contrast"]
    assert set(contrast) == {"model", "constant", "layout"}
    for groups in contrast.values():
        assert all(0.0 <= m["visible"] <= 1.0 and m["n_objects"] > 0 for m in groups.values())
    assert all(m["recovered"] == 0.0 for m in contrast["constant"].values())


def test_validation_logs_object_abs_rel_and_visible_objects_from_the_class_maps():
    from mgdepth.train.step import _class_abs_rel

    gt, cls = _street_with_objects()
    blurred = np.full_like(gt, 15.0)
    classes = torch.from_numpy(np.stack([cls, cls]))[:, None]
    batch = {"has_classes": torch.tensor([True, True]), "classes": classes}
    out = _class_abs_rel(np.stack([gt, blurred]), np.stack([gt, gt]), batch)
    # objects pooled over both images: the exact one sees its car and pole, the blurred one neither
    assert out["objects_visible"] == pytest.approx(0.5)
    assert out["abs_rel_objects"] > 0
    assert _class_abs_rel(np.stack([gt]), np.stack([gt]), {}) == {}
