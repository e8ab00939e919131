"""Pinhole camera model with lens distortion, binning and ROI (the geometry of a ``sensor_msgs/CameraInfo``).

Conventions follow ROS ``image_geometry`` / OpenCV:

* points are in the camera's optical frame (z forward, x right, y down), the frame of the CameraInfo header;
* pixel coordinates put the centre of pixel (i, j) at (u, v) = (i, j); a point is *in the image* when
  ``0 <= u < width`` and ``0 <= v < height`` of the image actually published (after binning and ROI);
* the raw (distorted) image uses ``K`` and ``D``; the rectified image uses ``R`` then ``P``;
* binning 0 and 1 both mean "no binning"; the ROI is given in full-resolution pixels.  As ``image_geometry``
  does, the principal points of K and P are shifted by the ROI offset and then K and P rows are divided by
  the binning factors, so pixel coordinates are those of the binned/ROI'd image.  The ROI size (or the
  full size when the ROI width/height is 0) divided by the binning is the image size for both the raw and
  the rectified image (``image_geometry`` also shifts P by the raw, not the rectified, ROI).

Distortion models: ``plumb_bob`` (k1, k2, t1, t2, k3), ``rational_polynomial`` (k1, k2, t1, t2, k3, k4, k5,
k6) and ``equidistant`` (fisheye k1..k4 on the view angle).  An empty D (or the model names ``""``/``none``
with an empty D) means no distortion.

**Fold-back rule.**  A distortion polynomial fitted inside the field of view usually turns around outside
it, so points far off-axis (even behind the lens's useful angle) map back *into* the image.  For each camera
the radial mapping "undistorted normalised radius r -> distorted radius" is sampled once on a dense grid of
view angles up to 89.9 degrees; ``max_normalised_radius`` is the last sample before that mapping stops
strictly increasing (or becomes non-finite).  Points with ``sqrt(x^2 + y^2) / z`` beyond it are never valid.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from weedseg_ros.errors import CameraInfoError, PointCloudFormatError

__all__ = ["DISTORTION_MODELS", "PinholeCamera"]

# Number of D coefficients each supported model takes.
DISTORTION_MODELS: dict[str, int] = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}
_NO_DISTORTION_NAMES = ("", "none")

_FOLD_GRID_SIZE = 20001
_FOLD_MAX_ANGLE = np.radians(89.9)
_DEFAULT_MIN_DEPTH = 1e-6
_NEWTON_ITERATIONS = 12
_NEWTON_TOLERANCE = 1e-9
_UINT32_MAX = 2**32 - 1


def _matrix(value: Any, shape: tuple[int, int], name: str) -> np.ndarray:
    try:
        array = np.array(value, dtype=np.float64).reshape(shape)
    except (TypeError, ValueError) as err:
        raise CameraInfoError(f"{name} must hold {shape[0] * shape[1]} numbers, got {value!r}") from err
    if not np.all(np.isfinite(array)):
        raise CameraInfoError(f"{name} is not finite: {array.tolist()}")
    array.setflags(write=False)
    return array


def _non_negative_int(value: Any, name: str) -> int:
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)) or not 0 <= value <= _UINT32_MAX:
        raise CameraInfoError(f"{name}={value!r} must be an integer in [0, 2^32) (a CameraInfo uint32)")
    return int(value)


def _standard_coefficients(model: str, D: tuple[float, ...]) -> tuple[str, tuple[float, ...]]:
    """(model, D) with the coefficient count this module implements, from what OpenCV / image_geometry accept.

    plumb_bob with 4 (k1, k2, p1, p2: k3 = 0); plumb_bob or rational_polynomial with 8, 12 or 14 (OpenCV's
    order k1, k2, p1, p2, k3, k4, k5, k6, s1..s4, tx, ty) as long as the thin-prism and tilt terms beyond the
    eighth are zero; equidistant exactly 4.  Anything else raises :class:`CameraInfoError`.
    """
    if model == "plumb_bob" and len(D) == 4:
        return model, D + (0.0,)
    if model in ("plumb_bob", "rational_polynomial") and len(D) in (8, 12, 14):
        if any(D[8:]):
            raise CameraInfoError(f"{model} with {len(D)} coefficients: thin-prism / tilt terms {D[8:]} are not supported")
        rational = D[:8]
        if model == "plumb_bob" and not any(rational[5:]):
            return model, rational[:5]
        return "rational_polynomial", rational
    if len(D) != DISTORTION_MODELS[model]:
        raise CameraInfoError(f"{model} takes {DISTORTION_MODELS[model]} coefficients, got {len(D)}")
    return model, D


@dataclasses.dataclass(frozen=True, eq=False)
class PinholeCamera:
    """Immutable camera model; ``project`` maps 3-D points (camera optical frame) to image pixels."""

    width: int
    height: int
    K: np.ndarray
    D: tuple[float, ...] = ()
    distortion_model: str = "plumb_bob"
    R: np.ndarray | None = None
    P: np.ndarray | None = None
    binning_x: int = 0
    binning_y: int = 0
    roi: tuple[int, int, int, int, bool] = (0, 0, 0, 0, False)

    def __post_init__(self) -> None:
        width = _non_negative_int(self.width, "width")
        height = _non_negative_int(self.height, "height")
        if width == 0 or height == 0:
            raise CameraInfoError(f"camera image size {width}x{height} is empty (uncalibrated camera?)")
        K = _matrix(self.K, (3, 3), "K")
        if not np.any(K):
            raise CameraInfoError("K is all zeros (camera not calibrated)")
        if K[0, 0] <= 0 or K[1, 1] <= 0 or np.any(np.abs(K[2] - (0.0, 0.0, 1.0)) > 1e-9) or K[1, 0] != 0:
            raise CameraInfoError(f"K is not an intrinsic matrix [[fx,s,cx],[0,fy,cy],[0,0,1]]: {K.tolist()}")
        model = str(self.distortion_model)
        try:
            D = tuple(float(v) for v in np.asarray(self.D, dtype=np.float64).reshape(-1))
        except (TypeError, ValueError) as err:
            raise CameraInfoError(f"D must be a sequence of numbers, got {self.D!r}") from err
        if not all(np.isfinite(D)):
            raise CameraInfoError(f"D is not finite: {D}")
        if model in _NO_DISTORTION_NAMES:
            if any(D):
                raise CameraInfoError(f"distortion model {model!r} with non-zero coefficients {D}")
            model, D = "plumb_bob", ()
        elif model not in DISTORTION_MODELS:
            raise CameraInfoError(f"unknown distortion model {model!r} (supported: {sorted(DISTORTION_MODELS)})")
        elif D:
            model, D = _standard_coefficients(model, D)
        R = np.eye(3) if self.R is None else _matrix(self.R, (3, 3), "R")
        if not np.any(R):
            R = np.eye(3)  # several drivers publish an all-zero R for a monocular camera
        if np.any(np.abs(R.T @ R - np.eye(3)) > 1e-4) or np.linalg.det(R) < 0:
            raise CameraInfoError(f"R is not a rotation matrix: {R.tolist()}")
        R = np.array(R)
        R.setflags(write=False)
        if self.P is None:
            P = np.hstack([K, np.zeros((3, 1))])
            P.setflags(write=False)
        else:
            P = _matrix(self.P, (3, 4), "P")
        binning_x = _non_negative_int(self.binning_x, "binning_x")
        binning_y = _non_negative_int(self.binning_y, "binning_y")
        roi = self._checked_roi(width, height)
        for name, value in (("width", width), ("height", height), ("K", K), ("D", D), ("distortion_model", model),
                            ("R", R), ("P", P), ("binning_x", binning_x), ("binning_y", binning_y), ("roi", roi)):
            object.__setattr__(self, name, value)
        self._derive()

    def _checked_roi(self, width: int, height: int) -> tuple[int, int, int, int, bool]:
        try:
            x_offset, y_offset, roi_width, roi_height, do_rectify = self.roi
        except (TypeError, ValueError) as err:
            raise CameraInfoError(f"roi must be (x_offset, y_offset, width, height, do_rectify), got {self.roi!r}") from err
        x_offset, y_offset = _non_negative_int(x_offset, "roi.x_offset"), _non_negative_int(y_offset, "roi.y_offset")
        roi_width, roi_height = _non_negative_int(roi_width, "roi.width"), _non_negative_int(roi_height, "roi.height")
        if roi_width == 0 or roi_height == 0:
            if x_offset or y_offset:
                raise CameraInfoError(f"roi has an offset ({x_offset}, {y_offset}) but no size")
            roi_width = roi_height = 0
        elif x_offset + roi_width > width or y_offset + roi_height > height:
            raise CameraInfoError(f"roi {self.roi} does not fit in the {width}x{height} image")
        return (x_offset, y_offset, roi_width, roi_height, bool(do_rectify))

    def _derive(self) -> None:
        """Pre-compute K and P of the published (binned/ROI'd) image and the fold-back radius."""
        scale_x = 1.0 / max(self.binning_x, 1)
        scale_y = 1.0 / max(self.binning_y, 1)
        x_offset, y_offset, roi_width, roi_height, _ = self.roi
        K_image = np.array(self.K)
        P_image = np.array(self.P)
        for M in (K_image, P_image):
            M[0, 2] -= x_offset
            M[1, 2] -= y_offset
            M[0] *= scale_x
            M[1] *= scale_y
        for M in (K_image, P_image):
            M.setflags(write=False)
        object.__setattr__(self, "_K_image", K_image)
        object.__setattr__(self, "_P_image", P_image)
        full_w = roi_width or self.width
        full_h = roi_height or self.height
        size = (full_w // max(self.binning_x, 1), full_h // max(self.binning_y, 1))
        if size[0] == 0 or size[1] == 0:
            raise CameraInfoError(f"binning {self.binning_x}x{self.binning_y} leaves an empty image")
        object.__setattr__(self, "_image_size", size)
        radii = np.tan(np.linspace(0.0, _FOLD_MAX_ANGLE, _FOLD_GRID_SIZE))
        with np.errstate(all="ignore"):
            mapped = self._radial_map(radii)
        good = np.isfinite(mapped[1:]) & (np.diff(mapped) > 0)
        bad = np.flatnonzero(~good)
        # Sample i-1 lies before the turning point whichever side of sample i it falls (conservative).
        last = int(bad[0]) - 1 if bad.size else radii.size - 1
        if last <= 0:
            raise CameraInfoError(f"distortion {self.D} folds back at the optical axis")
        object.__setattr__(self, "_r_max", float(radii[last]))
        object.__setattr__(self, "_table", (radii[: last + 1], mapped[: last + 1]))

    # ------------------------------------------------------------------ properties
    @property
    def image_size(self) -> tuple[int, int]:
        """(width, height) of the published image (after ROI and binning)."""
        return self._image_size  # type: ignore[attr-defined]

    @property
    def K_image(self) -> np.ndarray:
        """Intrinsic matrix of the published raw image (ROI shift and binning applied)."""
        return self._K_image  # type: ignore[attr-defined]

    @property
    def P_image(self) -> np.ndarray:
        """Projection matrix of the published rectified image (ROI shift and binning applied)."""
        return self._P_image  # type: ignore[attr-defined]

    @property
    def max_normalised_radius(self) -> float:
        """Largest ``sqrt(x^2 + y^2) / z`` that projects validly (see the fold-back rule in the module doc)."""
        return self._r_max  # type: ignore[attr-defined]

    @property
    def has_distortion(self) -> bool:
        return any(self.D)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, PinholeCamera):
            return NotImplemented
        return (
            (self.width, self.height, self.D, self.distortion_model, self.binning_x, self.binning_y, self.roi)
            == (other.width, other.height, other.D, other.distortion_model, other.binning_x, other.binning_y, other.roi)
            and np.array_equal(self.K, other.K) and np.array_equal(self.R, other.R) and np.array_equal(self.P, other.P)
        )

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def from_intrinsics(
        cls, width: int, height: int, fx: float, fy: float, cx: float, cy: float,
        D: tuple[float, ...] = (), distortion_model: str = "plumb_bob",
    ) -> "PinholeCamera":
        """A monocular camera (R = I, P = [K | 0]) from focal lengths and principal point."""
        K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        return cls(width, height, K, tuple(D), distortion_model)

    # ------------------------------------------------------------------ distortion
    def _coefficients(self) -> np.ndarray:
        n = DISTORTION_MODELS[self.distortion_model]
        return np.asarray(self.D + (0.0,) * (n - len(self.D)), dtype=np.float64)

    def _radial_map(self, r: np.ndarray) -> np.ndarray:
        """Distorted radius of undistorted normalised radius ``r`` (tangential terms left out)."""
        c = self._coefficients()
        if self.distortion_model == "equidistant":
            theta = np.arctan(r)
            t2 = theta * theta
            return theta * (1.0 + t2 * (c[0] + t2 * (c[1] + t2 * (c[2] + t2 * c[3]))))
        r2 = r * r
        numerator = 1.0 + r2 * (c[0] + r2 * (c[1] + r2 * c[4]))
        if self.distortion_model == "rational_polynomial":
            denominator = 1.0 + r2 * (c[5] + r2 * (c[6] + r2 * c[7]))
            factor = np.where(denominator > 0, numerator / np.where(denominator > 0, denominator, 1.0), np.nan)
        else:
            factor = numerator
        return r * factor

    def distort(self, x: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distorted normalised coordinates of undistorted normalised coordinates (x, y) = (X/Z, Y/Z)."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if not self.has_distortion:
            return x.copy(), y.copy()
        c = self._coefficients()
        r2 = x * x + y * y
        if self.distortion_model == "equidistant":
            r = np.sqrt(r2)
            theta_d = self._radial_map(r)
            scale = np.where(r > 1e-12, theta_d / np.where(r > 1e-12, r, 1.0), 1.0)
            return x * scale, y * scale
        radial = 1.0 + r2 * (c[0] + r2 * (c[1] + r2 * c[4]))
        if self.distortion_model == "rational_polynomial":
            radial = radial / (1.0 + r2 * (c[5] + r2 * (c[6] + r2 * c[7])))
        p1, p2 = c[2], c[3]
        xy = x * y
        xd = x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy
        return xd, yd

    def undistort(self, xd: np.ndarray, yd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Undistorted normalised coordinates of distorted ones (NaN where no solution within the fold radius).

        The radial part is inverted with the monotonic lookup table, then a few 2-D Newton steps (numerical
        Jacobian) absorb the tangential terms; vectorised over any shape.
        """
        xd = np.asarray(xd, dtype=np.float64)
        yd = np.asarray(yd, dtype=np.float64)
        if not self.has_distortion:
            return xd.copy(), yd.copy()
        radii, mapped = self._table  # type: ignore[attr-defined]
        rd = np.hypot(xd, yd)
        r0 = np.interp(rd, mapped, radii)
        scale = np.where(rd > 1e-15, r0 / np.where(rd > 1e-15, rd, 1.0), 1.0)
        x, y = xd * scale, yd * scale
        h = 1e-7
        tolerance = _NEWTON_TOLERANCE * np.maximum(1.0, rd)
        with np.errstate(all="ignore"):
            for _ in range(_NEWTON_ITERATIONS):
                fx, fy = self.distort(x, y)
                ex, ey = fx - xd, fy - yd
                if not np.any(np.hypot(ex, ey) >= tolerance):  # all converged (NaN entries cannot improve; rejected below)
                    break
                ax, ay = self.distort(x + h, y)
                bx, by = self.distort(x, y + h)
                j00, j10 = (ax - fx) / h, (ay - fy) / h
                j01, j11 = (bx - fx) / h, (by - fy) / h
                det = j00 * j11 - j01 * j10
                det = np.where(np.abs(det) > 1e-12, det, np.nan)
                x = x - (j11 * ex - j01 * ey) / det
                y = y - (j00 * ey - j10 * ex) / det
            fx, fy = self.distort(x, y)
            converged = np.hypot(fx - xd, fy - yd) < tolerance
        ok = converged & (np.hypot(x, y) <= self._r_max)  # type: ignore[attr-defined]
        return np.where(ok, x, np.nan), np.where(ok, y, np.nan)

    # ------------------------------------------------------------------ projection
    def project(
        self, points_cam: np.ndarray, *, rectified: bool = False, min_depth: float = _DEFAULT_MIN_DEPTH
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates of (N, 3) points in the camera optical frame and whether each is visible.

        ``valid`` = finite, depth > ``min_depth``, inside the fold radius (raw image) and inside
        [0, w) x [0, h) of :attr:`image_size`.  ``uv`` is NaN where no projection exists (behind the camera,
        non-finite, beyond the fold radius); points merely outside the image keep their coordinates.
        """
        points = np.asarray(points_cam)
        if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.number):
            raise PointCloudFormatError(f"points must be a numeric (N, 3) array, got {points.dtype} {points.shape}")
        points = points.astype(np.float64, copy=False)
        with np.errstate(all="ignore"):
            if rectified:
                P = self.P_image
                if not np.any(self.P) or P[0, 0] <= 0 or P[1, 1] <= 0:
                    raise CameraInfoError("rectified projection needs a calibrated P (it is zero or degenerate)")
                # One contiguous 3x3 product (P's left block times R) and column arithmetic: matmul with a
                # strided slice of P would take numpy's slow non-BLAS path.
                M = np.ascontiguousarray(P[:, :3] @ self.R)
                x, y, z = points[:, 0], points[:, 1], points[:, 2]
                rotated_z = self.R[2, 0] * x + self.R[2, 1] * y + self.R[2, 2] * z
                hu = M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + P[0, 3]
                hv = M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + P[1, 3]
                depth = M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + P[2, 3]
                front = np.isfinite(hu) & np.isfinite(hv) & (rotated_z > min_depth) & (depth > min_depth)
                safe = np.where(front, depth, 1.0)
                u = hu / safe
                v = hv / safe
            else:
                z = points[:, 2]
                front = np.isfinite(points).all(axis=1) & (z > min_depth)
                safe = np.where(front, z, 1.0)
                x = points[:, 0] / safe
                y = points[:, 1] / safe
                front &= x * x + y * y <= self._r_max ** 2  # type: ignore[attr-defined]
                xd, yd = self.distort(x, y)
                K = self.K_image
                u = K[0, 0] * xd + K[0, 1] * yd + K[0, 2]
                v = K[1, 1] * yd + K[1, 2]
            width, height = self.image_size
            # Pixel centres are at integers, so the image spans [-0.5, width - 0.5) x [-0.5, height - 0.5).
            valid = front & (u >= -0.5) & (u < width - 0.5) & (v >= -0.5) & (v < height - 0.5)
        uv = np.stack([np.where(front, u, np.nan), np.where(front, v, np.nan)], axis=1)
        return uv, valid

    def pixel_rays(self, *, rectified: bool = False) -> np.ndarray:
        """Unit ray direction (camera optical frame) through every pixel centre: (height, width, 3) float64.

        Raw image: pixel -> K^-1 -> undistort.  Rectified image: pixel -> P^-1 (monocular part) -> R^T.
        Pixels with no ray (outside the distortion's monotonic range) are NaN.  A simulator renders the raw
        image by casting exactly these rays, so its pixels agree with :meth:`project`.  Costs ~0.5 s for a
        distorted 1280x1024 camera: compute once per camera and keep the result.
        """
        width, height = self.image_size
        u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
        if rectified:
            P = self.P_image
            if not np.any(self.P) or P[0, 0] <= 0 or P[1, 1] <= 0:
                raise CameraInfoError("rectified rays need a calibrated P (it is zero or degenerate)")
            y = (v - P[1, 2]) / P[1, 1]
            x = (u - P[0, 2] - P[0, 1] * y) / P[0, 0]
            rays = np.stack([x, y, np.ones_like(x)], axis=-1) @ self.R  # R^T applied to row vectors
        else:
            K = self.K_image
            yd = (v - K[1, 2]) / K[1, 1]
            xd = (u - K[0, 2] - K[0, 1] * yd) / K[0, 0]
            x, y = self.undistort(xd, yd)
            rays = np.stack([x, y, np.ones_like(x)], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)
