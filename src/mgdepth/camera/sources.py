"""The user's own camera: intrinsics (and lens distortion) from whatever the user has.

Sources, in order of precedence (:func:`resolve_camera` takes the first one given):

1. explicit ``fx fy cx cy`` (or a ``cam.txt`` 3x3 / 3x4 file) at the frames' size;
2. a horizontal field of view (square pixels, principal point at the centre);
3. an OpenCV calibration file, YAML (``cv::FileStorage``'s ``!!opencv-matrix``, or ROS
   ``camera_info``) or JSON: camera matrix, distortion coefficients, optionally the image size and
   the distortion model (``fisheye``/``equidistant`` for the fisheye model);
4. a COLMAP ``cameras.txt`` (models SIMPLE_PINHOLE, PINHOLE, SIMPLE_RADIAL, RADIAL, OPENCV,
   OPENCV_FISHEYE, SIMPLE_RADIAL_FISHEYE, RADIAL_FISHEYE; COLMAP puts the centre of the top-left
   pixel at (0.5, 0.5), mgdepth at (0, 0), so 0.5 is taken off cx and cy);
5. the prepared scene's ``cam.txt``, where the input is one;
6. a photo's EXIF ``FocalLengthIn35mmFilm``: fx = fy = f35 * (image diagonal in pixels) / 43.27 mm
   (the 36x24 mm frame's diagonal), principal point at the centre.

Pixel centres are at integer coordinates (mgdepth's and OpenCV's convention). Distortion follows
OpenCV: ``radtan`` is (k1, k2, p1, p2, k3), ``fisheye`` is (k1, k2, k3, k4) of the equidistant
model ``theta_d = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)``.
A calibration made at another resolution with the same aspect ratio is rescaled to the frames.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from mgdepth.camera.cam_txt import read_intrinsics
from mgdepth.errors import MgdepthError
from mgdepth.limits import MIN_FOCAL, RANGES, check_distortion, check_intrinsics
from mgdepth.safe_paths import (
    MAX_CONFIG_BYTES,
    MAX_TEXT_BYTES,
    parse_json,
    parse_yaml,
    read_regular_text,
    shown,
)

DIAGONAL_35MM = math.hypot(36.0, 24.0)  # 43.27 mm
EXIF_IFD = 0x8769
EXIF_FOCAL_35MM = 0xA405
DISTORTION_MODELS = ("radtan", "fisheye")


@dataclass(frozen=True)
class Camera:
    """Intrinsics ``K`` at size ``hw`` = (H, W) (None: the frames' size, whatever it is), lens
    distortion in OpenCV's order, and a sentence saying where it came from."""

    K: np.ndarray
    source: str
    hw: tuple[int, int] | None = None
    model: str = "radtan"
    distortion: np.ndarray = field(default_factory=lambda: np.zeros(5))
    ignored: tuple[str, ...] = ()  # other sources that were given but lost on precedence

    @property
    def distorted(self) -> bool:
        return bool(np.any(np.asarray(self.distortion) != 0)) or self.model == "fisheye"

    def at_size(self, hw: tuple[int, int]) -> Camera:
        """This camera for frames of size ``hw``: rescaled when calibrated at another size of the
        same aspect ratio; :class:`MgdepthError` when the aspect ratios differ or the intrinsics at
        that size are outside the range a real camera has (mgdepth.limits.RANGES)."""
        hw = (int(hw[0]), int(hw[1]))
        if self.hw is None or self.hw == hw:
            check_intrinsics(self.K, hw, f"{self.source} at {hw[1]}x{hw[0]}")
            return replace(self, hw=hw)
        h0, w0 = self.hw
        if abs(hw[1] / hw[0] - w0 / h0) > 0.01 * (w0 / h0):
            raise MgdepthError(
                f"{self.source} is for {w0}x{h0} images but the frames are {hw[1]}x{hw[0]}, another aspect "
                "ratio: cropped frames need their own calibration (or give --intrinsics for this size)."
            )
        sx, sy = hw[1] / w0, hw[0] / h0
        K = np.array(self.K, dtype=np.float64, copy=True)
        K[0, 0] *= sx
        K[0, 1] *= sx
        K[1, 1] *= sy
        K[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
        K[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        source = f"{self.source}, rescaled from {w0}x{h0} to {hw[1]}x{hw[0]}"
        check_intrinsics(K, hw, source)
        return replace(self, K=K, hw=hw, source=source)

    def describe(self) -> str:
        K = self.K
        text = (
            f"intrinsics from {self.source}: fx={K[0, 0]:.2f} fy={K[1, 1]:.2f} cx={K[0, 2]:.2f} "
            f"cy={K[1, 2]:.2f}"
        )
        if self.distorted:
            coeffs = " ".join(f"{c:.4g}" for c in np.asarray(self.distortion))
            text += f"; {self.model} distortion {coeffs}"
        if self.ignored:
            text += f" (also given, lower precedence, not used: {', '.join(self.ignored)})"
        return text


# --------------------------------------------------------------------------- checks


def _matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float64)


def checked_K(K, where: str) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.isfinite(K).all():
        raise MgdepthError(f"{where}: the camera matrix must be 3x3 and finite, got {K.tolist()}")
    if K[0, 0] < MIN_FOCAL or K[1, 1] < MIN_FOCAL:  # 0 or a denormal makes K singular
        raise MgdepthError(
            f"{where}: focal lengths fx={K[0, 0]:g} fy={K[1, 1]:g} must be >= {MIN_FOCAL:g} px."
        )
    if not np.allclose(K[2], [0.0, 0.0, 1.0], atol=1e-6) or abs(K[1, 0]) > 1e-9:
        raise MgdepthError(f"{where}: not a camera matrix (last row 0 0 1, upper triangular): {K.tolist()}")
    check_intrinsics(K, None, where)
    return K


def _distortion(values, model: str, where: str) -> np.ndarray:
    d = np.asarray(values, dtype=np.float64).reshape(-1)
    if not np.isfinite(d).all():
        raise MgdepthError(f"{where}: distortion coefficients must be finite, got {d.tolist()}")
    if model == "fisheye":
        if d.size > 4 and np.any(d[4:] != 0):
            raise MgdepthError(f"{where}: the fisheye model has 4 coefficients (k1..k4), got {d.size}")
        d = np.pad(d[:4], (0, 4 - min(d.size, 4)))
        check_distortion(model, d, where)
        return d
    if d.size > 5 and np.any(d[5:] != 0):
        raise MgdepthError(
            f"{where}: only k1 k2 p1 p2 k3 are supported (the rational and thin-prism terms k4.. are not), "
            f"got {d.size} non-zero-padded coefficients"
        )
    d = np.pad(d[:5], (0, 5 - min(d.size, 5)))
    check_distortion(model, d, where)
    return d


# --------------------------------------------------------------------------- the sources


def explicit_camera(values) -> Camera:
    """``fx fy cx cy`` as four numbers."""
    fx, fy, cx, cy = (float(v) for v in values)
    if not all(math.isfinite(v) for v in (fx, fy, cx, cy)) or fx < MIN_FOCAL or fy < MIN_FOCAL:
        raise MgdepthError(
            f"--intrinsics {fx:g} {fy:g} {cx:g} {cy:g}: fx, fy must be >= {MIN_FOCAL:g} pixels (0 or a "
            "denormal makes K singular) and all values finite."
        )
    return Camera(_matrix(fx, fy, cx, cy), f"--intrinsics {fx:g} {fy:g} {cx:g} {cy:g}")


def cam_txt_camera(path: Path) -> Camera:
    return Camera(read_intrinsics(path), f"intrinsics file {path}")


def fov_camera(hfov_deg: float, hw: tuple[int, int]) -> Camera:
    if not (math.isfinite(hfov_deg) and 0.0 < hfov_deg < 180.0):
        raise MgdepthError(f"--hfov {hfov_deg} must be a horizontal field of view in (0, 180) degrees.")
    h, w = hw
    f = 0.5 * w / math.tan(math.radians(hfov_deg) / 2)
    return Camera(_matrix(f, f, (w - 1) / 2, (h - 1) / 2), f"--hfov {hfov_deg:g} deg", hw=(h, w))


# A calibration's image side and its matrices' number of values: far above any real camera, low enough that
# a typo (an extra digit, 1e9) or a hostile file is one clear error.
MAX_CALIBRATION_SIDE = int(RANGES["image_side"][1])
MAX_CALIBRATION_VALUES = 64
_OPENCV_TAG = "tag:yaml.org,2002:opencv-matrix"


def _opencv_matrix(loader, node):
    return loader.construct_mapping(node, deep=True)


def _load_calibration(path: Path, where: str):
    """The calibration file's mapping: read guarded (regular file, 1 MiB), YAML without aliases, anchors or
    duplicate keys (``!!opencv-matrix`` tags allowed), or JSON without duplicate keys or non-finite
    numbers."""
    try:
        text = read_regular_text(path, "calibration file", MAX_CONFIG_BYTES)  # no FIFO, no /dev/zero, bounded
    except FileNotFoundError:
        raise MgdepthError(f"{where} does not exist; check the path given to --calibration.") from None
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)[:200]
        raise MgdepthError(f"cannot read {where} ({reason}); give an OpenCV YAML or JSON file.") from None
    if Path(path).suffix.lower() == ".json":
        data = parse_json(text, where, "give an OpenCV calibration as JSON or YAML")
    else:
        # cv::FileStorage writes "%YAML:1.0" (PyYAML wants "%YAML 1.0") and "!!opencv-matrix" tags.
        text = re.sub(r"^%YAML:1\.0\s*$", "", text, flags=re.MULTILINE).lstrip("-\n ")
        data = parse_yaml(text, where, {_OPENCV_TAG: _opencv_matrix}, "fix the file")
    if not isinstance(data, dict):
        raise MgdepthError(f"{where} must hold a mapping of names to values, not {shown(data)}.")
    return data


def _lookup(data: dict, names: tuple[str, ...], where: str):
    """The value of the first of ``names`` (case-insensitive) in ``data``; a name spelled twice in other
    cases (``K`` and ``k``) is ambiguous."""
    lowered: dict[str, object] = {}
    for key, value in data.items():
        low = str(key).lower()
        if low in lowered and low in (n.lower() for n in names):
            raise MgdepthError(
                f"{where}: the key {shown(low)} is given twice (in other cases); remove one of them."
            )
        lowered[low] = value
    for name in names:
        if name.lower() in lowered:
            return lowered[name.lower()]
    return None


def _number(value, where: str, integer: bool = False) -> float | int:
    """A finite number (an integer where ``integer``) of a calibration file, or one clear error."""
    kind = "an integer" if integer else "a finite number"
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise MgdepthError(f"{where} must be {kind}, not {shown(value)}.")
    if isinstance(value, int) and value.bit_length() > 63:
        raise MgdepthError(f"{where} must be {kind} of sane size, not {shown(value)}.")
    if not math.isfinite(value):
        raise MgdepthError(f"{where} must be {kind}, not {value}.")
    if integer:
        if isinstance(value, float) and not value.is_integer():
            raise MgdepthError(f"{where} must be an integer, not {value!r}.")
        return int(value)
    return float(value)


def _numbers(value, where: str) -> np.ndarray:
    """A flat list of numbers, or a list of rows of equal length (a matrix), as float64."""
    if not isinstance(value, list | tuple):
        raise MgdepthError(f"{where} must be a list of numbers, not {shown(value)}.")
    if len(value) > MAX_CALIBRATION_VALUES:
        raise MgdepthError(f"{where} has {len(value)} values; a calibration matrix has at most "
                           f"{MAX_CALIBRATION_VALUES}. Check that it is the right file.")
    if value and all(isinstance(v, list | tuple) for v in value):
        lengths = {len(v) for v in value}
        if len(lengths) != 1:
            raise MgdepthError(f"{where} has rows of different lengths ({sorted(lengths)}); a matrix "
                               "needs rows of equal length.")
        rows = [[_number(x, f"{where} row {i + 1} value {j + 1}") for j, x in enumerate(r)] for i, r in
                enumerate(value)]
        return np.asarray(rows, dtype=np.float64)
    return np.asarray([_number(x, f"{where} value {i + 1}") for i, x in enumerate(value)], dtype=np.float64)


def _as_array(value, where: str) -> np.ndarray:
    if isinstance(value, dict):  # opencv-matrix / ROS: {rows, cols, data}
        data = value.get("data")
        if data is None:
            raise MgdepthError(f"{where} has no 'data' list; an OpenCV matrix is {{rows, cols, data}}.")
        arr = _numbers(data, f"{where} 'data'").reshape(-1)
        rows, cols = value.get("rows"), value.get("cols")
        if rows is not None or cols is not None:
            if rows is None or cols is None:
                raise MgdepthError(f"{where} gives only one of 'rows' and 'cols'; give both, or neither.")
            rows = _number(rows, f"{where} 'rows'", integer=True)
            cols = _number(cols, f"{where} 'cols'", integer=True)
            if rows < 1 or cols < 1 or rows * cols != arr.size:
                raise MgdepthError(f"{where}: rows x cols = {rows}x{cols}, but 'data' holds {arr.size} "
                                   "values; they must agree.")
            arr = arr.reshape(rows, cols)
        return arr
    return _numbers(value, where)


def _image_size(data: dict, where: str) -> tuple[int, int] | None:
    """(H, W) from ``image_width``/``image_height`` (or ``width``/``height``), else ``image_size`` [W, H]."""
    w, h = _lookup(data, ("image_width", "width"), where), _lookup(data, ("image_height", "height"), where)
    if w is not None or h is not None:
        if w is None or h is None:
            raise MgdepthError(f"{where} gives only one of image_width and image_height; give both.")
        w = _number(w, f"{where}: image_width", integer=True)
        h = _number(h, f"{where}: image_height", integer=True)
    else:
        size = _lookup(data, ("image_size", "imageSize"), where)
        if size is None:
            return None
        values = _as_array(size, f"{where}: image_size").reshape(-1)
        if values.size != 2:
            raise MgdepthError(f"{where}: image_size must be 2 values [width, height], got {values.size}.")
        w, h = (_number(float(v), f"{where}: image_size", integer=True) for v in values)
    if not (1 <= w <= MAX_CALIBRATION_SIDE and 1 <= h <= MAX_CALIBRATION_SIDE):
        raise MgdepthError(f"{where}: image size {w}x{h} must be 1 to {MAX_CALIBRATION_SIDE} pixels a side.")
    return (h, w)


def read_opencv_calibration(path: Path) -> Camera:
    """A camera from an OpenCV-style calibration file (YAML or JSON; see the module docstring)."""
    where = f"calibration file {path}"
    data = _load_calibration(Path(path), where)
    K_value = _lookup(data, ("camera_matrix", "cameraMatrix", "K", "intrinsic_matrix", "M"), where)
    if K_value is None:
        keys = [shown(str(k), 40) for k in list(data)[:20]]
        raise MgdepthError(
            f"{where} has no camera matrix (camera_matrix, cameraMatrix or K); keys: {', '.join(keys)}"
        )
    K_array = _as_array(K_value, f"{where}: camera matrix")
    if K_array.size != 9:
        raise MgdepthError(f"{where}: the camera matrix has {K_array.size} values; expected 9 (3x3).")
    K = checked_K(K_array.reshape(3, 3), where)
    model_value = _lookup(data, ("distortion_model", "model"), where)
    if model_value is not None and not isinstance(model_value, str):
        raise MgdepthError(f"{where}: distortion_model must be a name (plumb_bob, fisheye), not "
                           f"{shown(model_value)}.")
    model_name = (model_value or "radtan").lower()
    model = "fisheye" if model_name in ("fisheye", "equidistant", "kannala_brandt") else "radtan"
    if model_name not in ("fisheye", "equidistant", "kannala_brandt", "radtan", "plumb_bob", "pinhole"):
        raise MgdepthError(
            f"{where}: distortion model {shown(model_name)} is not supported; use plumb_bob/radtan or "
            "fisheye/equidistant."
        )
    d_value = _lookup(
        data, ("distortion_coefficients", "dist_coeffs", "distCoeffs", "distortion", "D", "dist"), where
    )
    coefficients = np.zeros(1) if d_value is None else _as_array(d_value, f"{where}: distortion coefficients")
    distortion = _distortion(coefficients, model, where)
    return Camera(K, f"OpenCV calibration {path}", _image_size(data, where), model, distortion)


# COLMAP model -> (parameter names, our distortion model)
_COLMAP_MODELS = {
    "SIMPLE_PINHOLE": ("f cx cy", "radtan"),
    "PINHOLE": ("fx fy cx cy", "radtan"),
    "SIMPLE_RADIAL": ("f cx cy k1", "radtan"),
    "RADIAL": ("f cx cy k1 k2", "radtan"),
    "OPENCV": ("fx fy cx cy k1 k2 p1 p2", "radtan"),
    "OPENCV_FISHEYE": ("fx fy cx cy k1 k2 k3 k4", "fisheye"),
    "SIMPLE_RADIAL_FISHEYE": ("f cx cy k1", "fisheye"),
    "RADIAL_FISHEYE": ("f cx cy k1 k2", "fisheye"),
}


def read_colmap_cameras(path: Path, camera_id: int | None = None) -> Camera:
    """A camera of a COLMAP ``cameras.txt`` (``CAMERA_ID MODEL WIDTH HEIGHT PARAMS...`` a line);
    ``camera_id`` picks one when the file holds several."""
    what = f"COLMAP cameras file {path}"
    try:
        lines = read_regular_text(path, "COLMAP cameras file", MAX_TEXT_BYTES).splitlines()  # no FIFO
    except FileNotFoundError:
        raise MgdepthError(f"{what} does not exist; check the path given to --colmap.") from None
    except (OSError, UnicodeDecodeError) as err:
        reason = err.strerror if isinstance(err, OSError) and err.strerror else str(err)[:200]
        raise MgdepthError(f"cannot read {what} ({reason}); give COLMAP's cameras.txt.") from None
    cameras = {}
    for number, line in enumerate(lines, 1):
        tokens = line.split("#", 1)[0].replace(",", " ").split()
        if not tokens:
            continue
        at = f"{path} line {number}"
        try:
            cid, model, width, height = int(tokens[0]), tokens[1].upper(), int(tokens[2]), int(tokens[3])
            params = [float(t) for t in tokens[4:]]
        except (ValueError, IndexError):
            raise MgdepthError(
                f"{at} is not 'CAMERA_ID MODEL WIDTH HEIGHT PARAMS...': expected integers, then numbers, got "
                f"{shown(line.strip())}"
            ) from None
        if not (0 <= cid < 2**63):
            raise MgdepthError(f"{at}: the camera id {shown(cid)} must be an integer from 0 to 2^63 - 1.")
        if not (1 <= width <= MAX_CALIBRATION_SIDE and 1 <= height <= MAX_CALIBRATION_SIDE):
            raise MgdepthError(
                f"{at}: the image size (WIDTH {shown(width, 40)}, HEIGHT {shown(height, 40)}) must be 1 to "
                f"{MAX_CALIBRATION_SIDE} pixels a side."
            )
        names = _COLMAP_MODELS.get(model, ("",))[0].split()
        for i, (token, value) in enumerate(zip(tokens[4:], params, strict=True)):
            if not math.isfinite(value):
                name = f"parameter {names[i]}" if i < len(names) else f"parameter {i + 1}"
                raise MgdepthError(f"{at}: {model} {name} is {shown(token, 40)}; it must be a finite number.")
        if len(params) > MAX_CALIBRATION_VALUES:
            raise MgdepthError(f"{at} has {len(params)} parameters; no COLMAP model has more than 12.")
        if cid in cameras:
            raise MgdepthError(
                f"{path} lists camera {cid} twice (lines {cameras[cid][4]} and {number}); remove one of them."
            )
        cameras[cid] = (model, width, height, params, number)
    if not cameras:
        raise MgdepthError(f"COLMAP cameras file {path} lists no camera.")
    if camera_id is None:
        if len(cameras) > 1:
            raise MgdepthError(
                f"{path} lists {len(cameras)} cameras ({', '.join(map(str, sorted(cameras)))}); choose one "
                "with --colmap-camera ID."
            )
        camera_id = next(iter(cameras))
    if camera_id not in cameras:
        listed = ", ".join(map(str, sorted(cameras)))
        raise MgdepthError(f"{path} has no camera {camera_id}; it lists {listed}.")
    model, width, height, params, number = cameras[camera_id]
    if model not in _COLMAP_MODELS:
        raise MgdepthError(
            f"{path} line {number}: COLMAP model {model} is not supported; use one of "
            f"{', '.join(_COLMAP_MODELS)} (or undistort the images with colmap image_undistorter)."
        )
    names, dist_model = _COLMAP_MODELS[model]
    names = names.split()
    if len(params) != len(names):
        raise MgdepthError(f"{path} line {number}: {model} has {len(names)} parameters ({' '.join(names)}), "
                           f"got {len(params)}.")
    p = dict(zip(names, params, strict=True))
    fx, fy = p.get("fx", p.get("f")), p.get("fy", p.get("f"))
    K = checked_K(_matrix(fx, fy, p["cx"] - 0.5, p["cy"] - 0.5), f"{path} line {number}")
    if dist_model == "fisheye":
        coeffs = [p.get(k, 0.0) for k in ("k1", "k2", "k3", "k4")]
    else:
        coeffs = [p.get(k, 0.0) for k in ("k1", "k2", "p1", "p2")] + [0.0]
    where = f"COLMAP {path} camera {camera_id} ({model})"
    return Camera(K, where, (height, width), dist_model, _distortion(coeffs, dist_model, where))


def exif_camera(path: Path, hw: tuple[int, int]) -> Camera | None:
    """A camera from a photo's EXIF 35 mm-equivalent focal length, or None when it has none."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as img:
            exif = img.getexif()
            value = exif.get_ifd(EXIF_IFD).get(EXIF_FOCAL_35MM) or exif.get(EXIF_FOCAL_35MM)
    except (OSError, UnidentifiedImageError, ValueError, SyntaxError):
        return None
    try:
        f35 = float(value) if value is not None else 0.0
    except (TypeError, ValueError):
        return None
    if not (math.isfinite(f35) and f35 > 0):
        return None
    h, w = hw
    f = f35 * math.hypot(w, h) / DIAGONAL_35MM
    return Camera(_matrix(f, f, (w - 1) / 2, (h - 1) / 2), f"EXIF FocalLengthIn35mmFilm {f35:g} mm of {path}",
                  hw=(h, w))


def resolve_camera(
    hw: tuple[int, int],
    *,
    explicit=None,
    hfov: float | None = None,
    calibration: Path | None = None,
    colmap: Path | None = None,
    colmap_camera: int | None = None,
    scene_K: np.ndarray | None = None,
    exif_image: Path | None = None,
) -> Camera | None:
    """The camera of frames of size ``hw`` from the first source given, in the module docstring's
    order (``explicit``: four numbers or a cam.txt path); None when no source gives one. Sources
    given but not used are listed in ``Camera.ignored``."""
    given: list[tuple[str, object]] = []
    if explicit is not None:
        given.append(("--intrinsics", lambda: _explicit(explicit)))
    if hfov is not None:
        given.append(("--hfov", lambda: fov_camera(hfov, hw)))
    if calibration is not None:
        given.append(("--calibration", lambda: read_opencv_calibration(calibration)))
    if colmap is not None:
        given.append(("--colmap", lambda: read_colmap_cameras(colmap, colmap_camera)))
    if scene_K is not None:
        scene = Camera(np.asarray(scene_K, np.float64), "the prepared scene's cam.txt")
        given.append(("the scene's cam.txt", lambda: scene))
    for index, (_name, make) in enumerate(given):
        camera = make()
        return replace(camera.at_size(hw), ignored=tuple(n for n, _ in given[index + 1 :]))
    if exif_image is not None:
        camera = exif_camera(exif_image, hw)
        if camera is not None:
            return camera.at_size(hw)
    return None


def _explicit(value) -> Camera:
    if isinstance(value, str | Path):
        return cam_txt_camera(Path(value))
    values = list(value)
    if len(values) == 1 and not _is_number(values[0]):
        return cam_txt_camera(Path(values[0]))
    if len(values) != 4 or not all(_is_number(v) for v in values):
        raise MgdepthError(
            f"--intrinsics takes four numbers FX FY CX CY (pixels, at the frames' size) or one cam.txt "
            f"path, got {' '.join(map(str, values))!r}."
        )
    return explicit_camera([float(v) for v in values])


def _is_number(value) -> bool:
    try:
        float(value)
    except (TypeError, ValueError):
        return False
    return True


__all__ = [
    "Camera",
    "exif_camera",
    "explicit_camera",
    "fov_camera",
    "read_colmap_cameras",
    "read_opencv_calibration",
    "resolve_camera",
]
