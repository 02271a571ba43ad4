"""The report's HTML page and its files: one self-contained file (every image an inline base64 PNG, the
CSS inline, nothing referring to an outside URL) and ``metrics.json`` beside it; and the plain-text
summary for the terminal.
"""

from __future__ import annotations

import datetime as _dt
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from mgdepth.errors import MgdepthError
from mgdepth.evaluation.baselines import BASELINE_LABELS
from mgdepth.evaluation.depth import METRIC_BETTER, METRIC_KEYS, METRIC_LABELS, format_depth_table
from mgdepth.io import atomic_write_json, atomic_write_text
from mgdepth.report.figures import (
    _top_disparity,
    colour_depth,
    loss_figure,
    png_data_uri,
    read_training_log,
    trajectory_figure,
)
from mgdepth.report.protocol import Evaluation, _path_length
from mgdepth.run_folder import REPORT_FILE, SUMMARY_FILE

DISPLAY_WIDTH = 448  # CSS width of one picture; small network-size images are upscaled


DEPTH_COLUMNS = tuple(zip(METRIC_KEYS, METRIC_LABELS, METRIC_BETTER, strict=True))
TRAJ_COLUMNS = (("t_err", "t_err (%)", "low"), ("r_err", "r_err (°/100 m)", "low"), ("ate", "ATE (m)", "low"))


# --------------------------------------------------------------------------- HTML

CSS = """
body { font-family: -apple-system, "Segoe UI", Roboto, Helvetica, Arial, sans-serif; margin: 0;
       color: #1d2733; background: #f4f6f8; line-height: 1.45; }
main { max-width: 1120px; margin: 0 auto; padding: 24px 28px 48px; }
header { background: #1d2733; color: #f4f6f8; padding: 22px 28px; }
header h1 { margin: 0 0 4px; font-size: 22px; font-weight: 600; }
header p { margin: 0; color: #b8c4d0; font-size: 13px; }
section { background: #fff; border-radius: 8px; padding: 18px 22px; margin: 18px 0;
          box-shadow: 0 1px 3px rgba(0,0,0,0.08); }
h2 { font-size: 17px; margin: 0 0 10px; }
h3 { font-size: 14px; margin: 16px 0 6px; color: #394b5e; }
p.caption { font-size: 13px; color: #52616f; margin: 6px 0 12px; }
table { border-collapse: collapse; font-size: 13px; margin: 6px 0 14px; }
th, td { padding: 5px 10px; text-align: right; border-bottom: 1px solid #e3e8ed; }
th:first-child, td:first-child { text-align: left; }
thead th { background: #eef2f5; font-weight: 600; }
td.best { font-weight: 700; color: #0b6e4f; }
tr.model td:first-child { font-weight: 600; }
.grid { display: grid; gap: 6px 10px; align-items: start; }
.grid figure { margin: 0; }
.grid img { width: 100%; image-rendering: pixelated; border-radius: 3px; display: block;
            outline: 1px solid #cfd7df; }  /* a white mask stays visible on the white page */
.grid figcaption, .colhead { font-size: 12px; color: #52616f; text-align: center; }
.colhead { font-weight: 600; }
img.plot { max-width: 100%; display: block; margin: 0 auto; }
ul.notes { font-size: 13px; color: #7a4b00; }
dl.kv { display: grid; grid-template-columns: max-content auto; gap: 2px 16px; font-size: 13px; }
dl.kv dt { color: #52616f; } dl.kv dd { margin: 0; font-family: ui-monospace, Menlo, monospace; }
details summary { cursor: pointer; font-size: 13px; color: #394b5e; }
"""


def _esc(value: Any) -> str:
    return html.escape(str(value), quote=True)


def _fmt(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "n/a"
    return f"{value:.{digits}f}" if isinstance(value, float | int) else _esc(value)


def _table(columns, rows: list[tuple[str, str, dict]]) -> str:
    """``rows``: (label, css class, values); the best value of each column is marked."""
    best = {}
    for key, _, direction in columns:
        values = [r[2].get(key) for r in rows]
        finite = [v for v in values if isinstance(v, float | int) and math.isfinite(v)]
        if len(finite) > 1:
            best[key] = min(finite) if direction == "low" else max(finite)
    head = "".join(f"<th>{_esc(title)} {'↓' if d == 'low' else '↑'}</th>" for _, title, d in columns)
    body = []
    for label, css, values in rows:
        cells = []
        for key, _, _ in columns:
            v = values.get(key)
            mark = ' class="best"' if key in best and v == best[key] else ""
            cells.append(f"<td{mark}>{_fmt(v)}</td>")
        body.append(f'<tr class="{css}"><td>{_esc(label)}</td>{"".join(cells)}</tr>')
    return f"<table><thead><tr><th>Method</th>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"


def _picture(uri: str, caption: str = "") -> str:
    cap = f"<figcaption>{_esc(caption)}</figcaption>" if caption else ""
    return f'<figure><img src="{uri}" alt="{_esc(caption)}">{cap}</figure>'


def _grid(columns: int, headers: list[str], cells: list[str]) -> str:
    heads = "".join(f'<div class="colhead">{_esc(h)}</div>' for h in headers)
    style = f"grid-template-columns: repeat({columns}, minmax(0, {DISPLAY_WIDTH}px));"
    return f'<div class="grid" style="{style}">{heads}{"".join(cells)}</div>'


def _metric_caption(ev: Evaluation) -> str:
    m = ev.trajectory.get("metric")
    if m is None:
        return ""
    factor = "none found" if m["length_factor"] is None else f"{m['length_factor']:.3f}"
    lengths = f"a length factor searched against the road ({factor})"
    if m.get("scale_source") == "depth-scale":  # the road search failed its trust check
        applied = m.get("applied_length_factor")
        whose = "PoseNet's lengths" if applied is None else f"an image-wide length factor ({applied:.3f})"
        lengths = f"{whose}: the road's length search was not trusted ({m['scale_source_reason']})"
    return (
        " In metres: depth scaled so the camera sits at its known height above the fitted road plane, "
        f"translations times that scale ({m['depth_scale']:.4g}) and {lengths}; t_err, r_err and ATE "
        "with no alignment, only both started at the first frame (a least-squares scale would still be "
        f"{m['length_ratio']:.3f}; docs/metric.md)."
    )


def _metrics_section(ev: Evaluation) -> str:
    depth_rows = [("mgdepth", "model", ev.depth["model"])]
    depth_rows += [
        (BASELINE_LABELS[k], "baseline", ev.depth[k]) for k in ("constant", "layout") if k in ev.depth
    ]
    traj_rows = [("mgdepth PoseNet", "model", ev.trajectory["model"])]
    if "refined" in ev.trajectory:
        traj_rows.append(
            (f"mgdepth PoseNet + refinement ({ev.refine_steps} steps)", "model", ev.trajectory["refined"])
        )
    if "metric" in ev.trajectory:
        m = ev.trajectory["metric"]
        traj_rows.append(
            (f"mgdepth PoseNet in metres from the camera height ({m['camera_height']:g} m), no alignment",
             "model", m)
        )
    traj_rows.append((BASELINE_LABELS["straight"], "baseline", ev.trajectory["straight"]))
    length = _path_length(ev.gt_poses)
    return (
        '<section id="metrics"><h2>Metrics beside the baselines</h2>'
        f"<h3>Depth: {len(ev.depth_names)} held-out test frames</h3>"
        + _table(DEPTH_COLUMNS, depth_rows)
        + '<p class="caption">The seven standard depth metrics, each prediction median-scaled to its ground '
        "truth and evaluated where 1e-3 &lt; depth &lt; 80 m; the baselines are a constant depth and the "
        "per-pixel median depth of the training frames (the street's average layout), so beating the "
        "latter means depth is read from each image's geometry.</p>"
        + _class_table(ev)
        + _distance_table(ev)
        + _contrast_table(ev)
        + f"<h3>Trajectory: sequence {_esc(ev.sequence)}, {len(ev.gt_poses)} frames, {length:.0f} m</h3>"
        + _table(TRAJ_COLUMNS, traj_rows)
        + '<p class="caption">KITTI drift t_err and r_err (scale-aligned, sub-sequences of 100–800 m) '
        "and the absolute trajectory error after a Sim(3) alignment, against a constant-velocity "
        "straight line of the same number of frames aligned the same way. PoseNet: its frame-to-frame "
        "poses chained (the paper's odometry); + refinement: each of those poses then moved by gradient "
        "steps on the photometric error of Eq. (4) against the DepthNet's depth (not in the paper; "
        "docs/method.md)."
        + _metric_caption(ev)
        + "</p>"
        + _pose_breakdown_table(ev)
        + (
            '<ul class="notes">' + "".join(f"<li>{_esc(n)}</li>" for n in ev.notes) + "</ul>"
            if ev.notes
            else ""
        )
        + "</section>"
    )


def _pose_breakdown_table(ev: Evaluation) -> str:
    """Whether the drift comes from the rotations or the translations (mgdepth.evaluation.pose_breakdown)."""
    if not ev.pose_breakdown:
        return ""
    labels = {"model": "mgdepth PoseNet", "refined": "mgdepth PoseNet + refinement"}
    body = []
    for key, b in ev.pose_breakdown.items():
        body.append(
            f"<tr><td>{_esc(labels.get(key, key))}</td><td>{_fmt(b['rotation_scale'])}</td>"
            f"<td>{_fmt(b['rotation_error_deg'], 4)} / {_fmt(b['true_rotation_deg'], 4)}</td>"
            f"<td>{_fmt(b['direction_error_deg'], 2)}</td><td>{_fmt(b['speed_slope'])}</td>"
            f"<td>{_fmt(b['true_rotations']['t_err'], 2)}</td>"
            f"<td>{_fmt(b['true_translations']['t_err'], 2)}</td></tr>"
        )
    return (
        "<h3>Where the drift comes from</h3>"
        "<table><thead><tr><th>Method</th><th>rotation scale</th><th>rotation error / true (°/frame)</th>"
        "<th>direction error (°)</th><th>speed slope</th><th>t_err, true rotations (%)</th>"
        f"<th>t_err, true translations (%)</th></tr></thead><tbody>{''.join(body)}</tbody></table>"
        '<p class="caption">Frame to frame against the truth: rotation scale = least-squares slope '
        "of the predicted rotation vectors on the true ones (1 = the right size, 0 = none); direction "
        "error = median angle between predicted and true translation directions; speed slope = how far "
        "each step's length follows the true one (1) or stays at one speed (0). The last two columns "
        "chain the prediction's translations with the true rotations, and its rotations with the true "
        "translations: the smaller t_err of the two names the part that limits the trajectory.</p>"
    )


def _class_table(ev: Evaluation) -> str:
    """Abs Rel and δ<1.25 of the model and the baselines on the pixels of each class group."""
    return _group_table(
        ev.depth_by_class,
        "Depth per class (pixels pooled over the test frames)",
        "class",
        "Each image median-scaled on all its pixels as above, then its pixels split by the world's class "
        "map. A layout prior does well on the ground; cars, poles and trees (\"objects\") are where depth "
        "must be read from the image.",
    )


def _distance_table(ev: Evaluation) -> str:
    """The same per band of true distance."""
    return _group_table(
        ev.depth_by_distance,
        "Depth per true distance (pixels pooled over the test frames)",
        "distance",
        "Each image median-scaled on all its pixels, then its pixels split by their true distance. "
        "pred/gt is the median of scaled prediction over truth: above 1 a band is predicted too far "
        "against the rest of its image (e.g. near objects merged into the background), below 1 too near.",
    )


def _contrast_table(ev: Evaluation) -> str:
    """Per object group: how many objects stand out of their surround in the predicted depth."""
    by_source = ev.object_contrast
    if not by_source or not by_source.get("model"):
        return ""
    sources = [("mgdepth", "model"), ("constant depth", "constant"), ("average layout", "layout")]
    sources = [(name, key) for name, key in sources if key in by_source]
    head = "".join(f"<th>{_esc(name)} visible</th><th>step</th>" for name, _ in sources)
    body = []
    for g, model in by_source["model"].items():
        cells = []
        for _, key in sources:
            m = by_source[key].get(g, {})
            cells.append(f"<td>{_fmt(m.get('visible'))}</td><td>{_fmt(m.get('recovered'))}</td>")
        body.append(
            f"<tr><td>{_esc(g)}</td><td>{model['n_objects']}</td><td>{_fmt(model['true_contrast'])}</td>"
            f"{''.join(cells)}</tr>"
        )
    return (
        "<h3>Objects as objects (each instance against its surround)</h3>"
        "<table><thead><tr><th>object</th><th>instances</th><th>true contrast</th>"
        f"{head}</tr></thead><tbody>{''.join(body)}</tbody></table>"
        '<p class="caption">Contrast = median depth of a 3-pixel ring around an object / median depth of the '
        "object. Objects whose true contrast is at least 1.25 count; step = log(predicted contrast) / "
        "log(true contrast), 1 the true depth step, 0 none (median over objects); visible = the fraction of "
        "objects that recover at least half the step. A map blurred into the street's shape scores near "
        "0.</p>"
    )


def _group_table(by_source, title: str, label: str, caption: str) -> str:
    if not by_source:
        return ""
    sources = [("mgdepth", "model"), ("constant depth", "constant"), ("average layout", "layout")]
    sources = [(name, key) for name, key in sources if key in by_source]
    head = "".join(f"<th>{_esc(name)} Abs Rel</th><th>δ&lt;1.25</th>" for name, _ in sources)
    body = []
    for g, model in by_source["model"].items():
        cells = []
        for _, key in sources:
            m = by_source[key].get(g, {})
            cells.append(f"<td>{_fmt(m.get('abs_rel'))}</td><td>{_fmt(m.get('a1'))}</td>")
        ratio = _fmt(model.get("median_ratio"))
        body.append(f"<tr><td>{_esc(g)}</td><td>{model['n_pixels']}</td><td>{ratio}</td>{''.join(cells)}</tr>")
    return (
        f"<h3>{_esc(title)}</h3>"
        f"<table><thead><tr><th>{_esc(label)}</th><th>pixels</th><th>mgdepth pred/gt</th>{head}</tr></thead>"
        f"<tbody>{''.join(body)}</tbody></table>"
        f'<p class="caption">{_esc(caption)}</p>'
    )


def _group_lines(title: str, by_source, width: int) -> str:
    """Plain-text abs rel per group for the model and the baselines, and the model's pred/gt."""
    keys = [k for k in ("model", "constant", "layout") if k in by_source]
    row = [f"{title:<{width}}"] + [f"{k.replace('model', 'mgdepth'):>9}" for k in keys] + [f"{'pred/gt':>8}"]
    out = [" ".join(row)]
    for g, model in by_source["model"].items():
        vals = [f"{_fmt(by_source[k].get(g, {}).get('abs_rel')):>9}" for k in keys]
        out.append(" ".join([f"{g:<{width}}", *vals, f"{_fmt(model.get('median_ratio')):>8}"]))
    return "\n".join(out)


def _masknet_tables(ev: Evaluation) -> str:
    mn = ev.masknet
    if mn is None:
        return ""
    labels = {
        "out_of_view": "out of view in the source",
        "occluded": "occluded in the source",
        "moving": "on moving cars",
        "visible_static": "visible and static",
    }
    rows = []
    for key, label in labels.items():
        c = mn.coverage[key]
        kept = _fmt(c.get("kept")) if "kept" in c else ""
        rows.append(
            f"<tr><td>{label}</td><td>{c['n_pixels']}</td><td>{_fmt(c['masked'])}</td><td>{kept}</td></tr>"
        )
    html = (
        f"<h3>What MaskNet masks: {mn.n_pairs} held-out target/source pairs, true depth and poses</h3>"
        "<table><thead><tr><th>target pixels</th><th>pixels</th><th>masked (M ≤ θ)</th>"
        f"<th>kept (M &gt; θ)</th></tr></thead><tbody>{''.join(rows)}</tbody></table>"
    )
    d = mn.discriminator
    if d:
        html += (
            "<h3>Discriminator on the same pairs</h3><table><thead><tr><th>inputs</th><th>accuracy</th>"
            "<th>on real</th><th>on fake</th><th>AUC (real above fake)</th></tr></thead><tbody>"
            f"<tr><td>as trained</td><td>{_fmt(d['accuracy'])}</td><td>{_fmt(d['real_accuracy'])}</td>"
            f"<td>{_fmt(d['fake_accuracy'])}</td><td>{_fmt(d.get('auc'))}</td></tr>"
            f"<tr><td>out-of-view border zeroed in both</td><td>{_fmt(d['accuracy_no_border'])}</td>"
            f"<td>{_fmt(d['real_accuracy_no_border'])}</td><td>{_fmt(d['fake_accuracy_no_border'])}</td>"
            f"<td>{_fmt(d.get('auc_no_border'))}</td></tr>"
            "<tr><td>real target resampled half a pixel (no reconstruction error)</td><td></td>"
            f"<td>{_fmt(d.get('shifted_real_called_real'))}</td><td></td><td>{_fmt(d.get('auc_shifted'))}</td></tr>"
            "</tbody></table>"
            '<p class="caption">A discriminator that separates real from fake by the black border of the '
            "warp rather than by the reconstruction loses accuracy when the border is removed from both: "
            "the gap between the two rows is the shortcut. The AUC (the chance that a real input scores "
            "above a fake one; 0.5 = no separation) shows that gap also when the discriminator calls every "
            "input real or every input fake, where both accuracies are 0.5. The last row feeds it the real "
            "target shifted by half a pixel, which blurs it as a warp does but reconstructs it exactly: a "
            "discriminator that calls those fake, or ranks them below the fakes (AUC of shifted reals "
            "against fakes below 0.5), tells images apart by resampling blur, not by reconstruction.</p>"
        )
    if mn.example is not None:
        m, cat = mn.example
        legend = np.zeros((*m.shape, 3), np.float32)
        legend[cat.visible_static] = (0.75, 0.75, 0.75)
        legend[cat.out_of_view] = (0.85, 0.2, 0.2)
        legend[cat.occluded] = (0.95, 0.75, 0.1)
        legend[cat.moving] = (0.2, 0.4, 0.9)
        html += _grid(
            2,
            ["MaskNet mask M", "True categories"],
            [
                _picture(png_data_uri(m), "white = kept"),
                _picture(png_data_uri(legend), "red: out of view, yellow: occluded, blue: moving"),
            ],
        )
    return html


def _depth_section(ev: Evaluation) -> str:
    cells = []
    for name, image, pred, gt in ev.examples:
        top = _top_disparity(gt)
        cells += [
            _picture(png_data_uri(image), name),
            _picture(png_data_uri(colour_depth(pred, top)), "predicted"),
            _picture(png_data_uri(colour_depth(gt, top)), "ground truth"),
        ]
    return (
        '<section id="depth"><h2>Depth on held-out frames</h2>'
        + _grid(3, ["Test image", "Predicted depth", "True depth"], cells)
        + '<p class="caption">Held-out test images beside the predicted and the rendered true depth, '
        "shown as inverse depth (bright = near, black = far or sky) with the prediction median-scaled "
        "to the truth and both on one colour scale.</p></section>"
    )


def _mask_section(ev: Evaluation) -> str:
    m = ev.masks
    if m is None:
        return (
            '<section id="masks"><h2>MaskNet and Boolean mask processing</h2>'
            '<p class="caption">This model has no MaskNet, so there are no masks to show.</p></section>'
        )
    rows4, rows3 = [], []
    for s in range(m.masks.shape[0]):
        label = f"source {s + 1}"
        rows4 += [
            _picture(png_data_uri(m.synthesized[s]), f"Î_s from {label}"),
            _picture(png_data_uri(m.target), "I_t"),
            _picture(png_data_uri(m.float_masked_target[s]), "M · I_t"),
            _picture(png_data_uri(m.masked_target[s]), "M_b · I_t"),
        ]
        rows3 += [
            _picture(png_data_uri(m.masks[s]), f"M ({label})"),
            _picture(png_data_uri(m.boolean_masks[s].astype(np.float32)), f"M_b = M > {m.theta:g}"),
            _picture(png_data_uri(m.masked_synthesized[s]), "M_b · Î_s"),
            _picture(png_data_uri(m.sources[s]), f"I_s ({label})"),
        ]
    return (
        '<section id="masks"><h2>MaskNet and Boolean mask processing (Fig. 4 and 5)</h2>'
        f"<h3>Snippet centred at {_esc(ev.mask_frame)}</h3>"
        + _grid(
            4, ["Synthesized target", "Real target", "FMP-processed target", "BMP-processed target"], rows4
        )
        + '<p class="caption">As the paper\'s Fig. 5: the target synthesized from each source by depth and '
        "pose (Eq. (3)), the real target, the target multiplied by the float mask (FMP, Eq. (16)), which "
        "only dims it, and by the Boolean mask (BMP, Eq. (13)), which blanks the same unreconstructed "
        "regions the synthesized image has.</p>"
        + _grid(4, ["MaskNet mask", "Boolean mask", "Discriminator fake input", "Source image"], rows3)
        + '<p class="caption">As the paper\'s Fig. 4: the MaskNet mask (white = explainable), its Boolean '
        "version (Eq. (12)), the masked synthesized image the discriminator sees as fake (Eq. (14); the "
        "BMP-processed target above is its real input) and the source it was warped from.</p>"
        + _masknet_tables(ev)
        + "</section>"
    )


def _trajectory_section(ev: Evaluation) -> str:
    uri = trajectory_figure(ev.gt_poses, ev.aligned, f"Sequence {ev.sequence}: top view")
    return (
        '<section id="trajectory"><h2>Trajectory</h2>'
        f'<img class="plot" src="{uri}" alt="trajectory top view">'
        '<p class="caption">Top view (x–z plane, as the paper\'s Fig. 7) of the full predicted trajectory, '
        "chained from PoseNet's frame-to-frame poses (and, where shown, those poses after the photometric "
        "refinement) and Sim(3)-aligned to the ground truth, with the straight-line baseline.</p></section>"
    )


def _training_section(run_dir: Path) -> str:
    train, val = read_training_log(run_dir)
    uri = loss_figure(train, val)
    if uri is None:
        body = '<p class="caption">This run folder has no training log (metrics.jsonl), so no curves.</p>'
    else:
        last = train[-1]["step"] if train else val[-1]["step"]
        body = (
            f'<img class="plot" src="{uri}" alt="loss curves">'
            f'<p class="caption">Loss terms logged during training up to step {last} (metrics.jsonl; faint: '
            "as logged, solid: running mean): the total generator loss of Eq. (1), its terms L_rec, "
            "L_smooth, L_scale, L_mask and L_GAN (with the discriminator's loss), and the validation "
            "photometric error and Abs Rel.</p>"
        )
    return f'<section id="training"><h2>Training curves</h2>{body}</section>'


def _flatten(values: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested dicts as dotted keys, for the key/value list."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, dict):
            out.update(_flatten(value, f"{prefix}{key}."))
        else:
            out[f"{prefix}{key}"] = value
    return out


def _details_section(ev: Evaluation, info: dict[str, Any]) -> str:
    rows = {
        "checkpoint": ev.checkpoint,
        "step": ev.step if ev.step is not None else "n/a",
        **{k: v for k, v in ev.model_info.items()},
        "evaluated on": ev.data_description,
        "evaluation time": f"{ev.seconds:.1f} s",
    }
    timings = info.get("timings") or {}
    extra = _flatten({k: v for k, v in info.items() if k != "timings"})
    kv = "".join(f"<dt>{_esc(k)}</dt><dd>{_esc(v)}</dd>" for k, v in {**rows, **extra}.items())
    timing_table = ""
    if timings:
        cells = "".join(f"<tr><td>{_esc(k)}</td><td>{v:.1f} s</td></tr>" for k, v in timings.items())
        timing_table = (
            "<h3>Stage timings</h3><table><thead><tr><th>Stage</th><th>Wall clock</th></tr></thead>"
            f"<tbody>{cells}</tbody></table>"
        )
    return f'<section id="details"><h2>Run details</h2><dl class="kv">{kv}</dl>{timing_table}</section>'


def render_html(ev: Evaluation, run_dir: Path, info: dict[str, Any] | None = None) -> str:
    """The whole report as one HTML string (no external resources)."""
    info = dict(info or {})
    summary = json.dumps({**ev.summary(), **info}, sort_keys=True, default=str).replace("</", "<\\/")
    created = _dt.datetime.now().strftime("%Y-%m-%d %H:%M")
    title = f"mgdepth report: {run_dir.name or run_dir}"
    return (
        "<!DOCTYPE html>\n"
        f'<html lang="en"><head><meta charset="utf-8"><title>{_esc(title)}</title>'
        '<meta name="viewport" content="width=device-width, initial-scale=1">'
        f"<style>{CSS}</style></head><body>"
        f"<header><h1>{_esc(title)}</h1><p>{_esc(ev.model_info['depth_encoder'])} DepthNet at "
        f"{ev.model_info['width']}×{ev.model_info['height']}, checkpoint {_esc(ev.checkpoint)} "
        f"(step {_esc(ev.step if ev.step is not None else 'n/a')}), evaluated on "
        f"{_esc(ev.data_description)}; {created}</p></header><main>"
        + _metrics_section(ev)
        + _depth_section(ev)
        + _mask_section(ev)
        + _trajectory_section(ev)
        + _training_section(run_dir)
        + _details_section(ev, info)
        + f'<script type="application/json" id="metrics-data">{summary}</script>'
        + "</main></body></html>\n"
    )


# --------------------------------------------------------------------------- writing


def write_outputs(
    ev: Evaluation, run_dir: Path, html_path: Path, json_path: Path, info: dict[str, Any] | None = None
) -> None:
    """Write ``report.html`` and ``metrics.json`` atomically."""
    info = dict(info or {})
    atomic_write_json(json_path, {**ev.summary(), **info})
    atomic_write_text(html_path, render_html(ev, run_dir, info))


def report_paths(run_dir: Path, out: str | Path | None) -> tuple[Path, Path]:
    """(report.html, metrics.json): RUN_DIR's by default; ``out`` FILE.html puts FILE.json beside it."""
    html_path = Path(out) if out is not None else run_dir / REPORT_FILE
    if html_path.suffix.lower() not in (".html", ".htm"):
        raise MgdepthError(f"--out {html_path} must end in .html (the metrics go beside it as .json)")
    return html_path, (run_dir / SUMMARY_FILE if out is None else html_path.with_suffix(".json"))


def format_summary(ev: Evaluation) -> str:
    """Plain-text tables for the terminal: depth (papers' layout) and trajectory."""
    names = {"model": "mgdepth", "constant": "constant depth", "layout": "average layout",
             "refined": "mgdepth + refinement"}
    width = max(len(n) for n in names.values())
    names = {k: v.ljust(width) for k, v in names.items()}  # one name width: the columns line up
    tables = [
        format_depth_table(ev.depth[k], names[k]) for k in ("model", "constant", "layout") if k in ev.depth
    ]
    lines = [tables[0]] + [t.splitlines()[-1] for t in tables[1:]]
    traj = [f"{'trajectory':<{width}} {'t_err %':>8} {'r_err °/100m':>13} {'ATE m':>8}"]
    rows = (("model", "mgdepth"), ("refined", "mgdepth + refinement"), ("straight", "straight line"))
    for key, label in rows:
        if key not in ev.trajectory:
            continue
        t = ev.trajectory[key]
        traj.append(
            f"{label:<{width}} {_fmt(t['t_err'], 2):>8} {_fmt(t['r_err'], 2):>13} {_fmt(t['ate'], 2):>8}"
        )
    text = "\n".join(lines) + "\n\n" + "\n".join(traj)
    breakdowns = (("abs rel per class", ev.depth_by_class), ("abs rel per distance", ev.depth_by_distance))
    for title, groups in breakdowns:
        if groups:
            text += "\n\n" + _group_lines(title, groups, width)
    if ev.object_contrast.get("model"):
        keys = [k for k in ("model", "constant", "layout") if k in ev.object_contrast]
        text += "\n\n" + " ".join(
            [f"{'objects visible':<{width}}"] + [f"{k.replace('model', 'mgdepth'):>9}" for k in keys]
        )
        for g in ev.object_contrast["model"]:
            vals = [f"{_fmt(ev.object_contrast[k].get(g, {}).get('visible')):>9}" for k in keys]
            text += "\n" + " ".join([f"{g:<{width}}", *vals])
    if ev.masknet is not None:
        c, d = ev.masknet.coverage, ev.masknet.discriminator
        text += (
            f"\n\nMaskNet (M <= theta): out of view {_fmt(c['out_of_view']['masked'])}, occluded "
            f"{_fmt(c['occluded']['masked'])}, moving {_fmt(c['moving']['masked'])}; visible static kept "
            f"{_fmt(c['visible_static'].get('kept'))}"
        )
        if d:
            text += (
                f"\ndiscriminator accuracy {_fmt(d['accuracy'])}, "
                f"border removed {_fmt(d['accuracy_no_border'])} (AUC {_fmt(d.get('auc'))} / "
                f"{_fmt(d.get('auc_no_border'))}), "
                f"half-pixel-shifted real called real {_fmt(d.get('shifted_real_called_real'))} "
                f"(AUC against the fakes {_fmt(d.get('auc_shifted'))})"
            )
    return text
