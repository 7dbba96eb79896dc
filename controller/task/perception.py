"""Where the box and the goal are: one Kalman filter (filterpy) per object, in the odometry frame.

The paper estimates out-of-sight objects with a Bayesian filter. Here each object is a static
point ``(x, y)`` in the odometry frame. Its process noise is what makes a remembered position
go stale: odometry drifts as the robot drives and, above all, turns (a heading error of
``delta`` rad displaces an object ``d`` metres away by ``d * delta``), and the box may be
pushed while the robot is next to it. So the uncertainty of an object out of the camera's narrow
view grows with the robot's motion (and slowly with time). A camera blob (bearing, range) is
turned into a point with the robot's odometry pose, its covariance propagated through that
polar-to-Cartesian map (the linearised measurement), and fused by the standard KF update. A
measurement far outside the estimate's uncertainty (the box was moved) re-initialises the filter.

The learner's state is computed from these estimates, never from a simulator's truth.
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import msgspec
import numpy as np
from filterpy.kalman import KalmanFilter

from controller.task.discretiser import Discretiser
from controller.task.frame import TaskFrame, wrap_angle
from interfaces.messages import Blob, BlobList, Odometry

Colour = Literal["box", "goal"]


class PerceptionConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """Noise model of the blob measurements and of the objects (SI units)."""

    bearing_sigma: float = math.radians(1.5)
    """Standard deviation (rad) of a blob's bearing."""
    range_sigma: float = 0.03
    """Standard deviation (m) of a blob's range at zero range..."""
    range_sigma_per_metre: float = 0.06
    """...growing by this much (m) per metre of range (range comes from apparent size)."""
    box_side: float = 0.3
    """Edge (m) of the square box, whose range is computed here from the blob's apparent
    width: that width lies between the side (seen face-on) and the diagonal (corner-on)."""
    fov: float = math.radians(60.0)
    """The camera's horizontal field of view (rad)."""
    edge_margin: float = math.radians(1.0)
    """Blobs reaching within this (rad) of the image edge are cut off, their range too long:
    they are not used."""
    drift_rate: float = 1e-5
    """Variance growth (m^2/s) of every estimate per axis, robot standing still."""
    drive_noise: float = 4e-3
    """Variance growth (m^2 per metre driven) from odometry's distance and yaw drift."""
    turn_noise: float = 5e-3
    """Heading variance (rad^2 per radian turned) of odometry; it displaces an object by its
    distance times the heading error."""
    box_contact_noise: float = 5e-2
    """Extra box variance (m^2 per metre driven) while the robot is within
    ``contact_distance`` of it: it may be pushing it."""
    contact_distance: float = 0.5
    """Robot-to-box-centre distance (m) under which the robot may be pushing the box."""
    located_sigma: float = 0.2
    """Largest standard deviation (m) along any axis for an object to count as located."""
    gate: float = 25.0
    """Squared Mahalanobis distance of a measurement beyond which the filter re-initialises."""

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"PerceptionConfig.{name} must be finite and > 0, got {value}")


class Estimate(NamedTuple):
    """An object's estimated position (m, odometry frame) and its 2x2 covariance (m^2)."""

    x: float
    y: float
    covariance: np.ndarray
    stamp: float
    """Time (s) the estimate was last corrected by a measurement."""

    @property
    def sigma(self) -> float:
        """The largest standard deviation (m): square root of the covariance's top eigenvalue."""
        (a, b), (_, d) = self.covariance
        half_trace, det = 0.5 * (a + d), a * d - b * b
        return math.sqrt(half_trace + math.sqrt(max(half_trace * half_trace - det, 0.0)))

    @property
    def point(self) -> tuple[float, float]:
        """The position (x, y) in metres."""
        return self.x, self.y


class ObjectFilter:
    """A static 2D point tracked by a filterpy KalmanFilter (F = H = I)."""

    def __init__(self) -> None:
        self.kf = KalmanFilter(dim_x=2, dim_z=2)
        self.kf.F = np.eye(2)
        self.kf.H = np.eye(2)
        self.initialised = False
        self.seen = 0.0

    def grow(self, variance: float) -> None:
        """The predict step: add ``variance`` (m^2) per axis to the covariance."""
        if self.initialised and variance > 0.0:
            self.kf.predict(Q=np.eye(2) * variance)

    def correct(self, z: np.ndarray, r: np.ndarray, gate: float, stamp: float) -> None:
        """Fuse a point measurement ``z`` with covariance ``r``; restart on a gross outlier."""
        self.seen = stamp
        if self.initialised:
            innovation = z - self.kf.x
            if float(innovation @ np.linalg.solve(self.kf.P + r, innovation)) <= gate:
                self.kf.update(z, R=r)
                return
        self.kf.x = z.copy()
        self.kf.P = r.copy()
        self.initialised = True

    def estimate(self) -> Estimate | None:
        """The current estimate, or None before the first measurement."""
        if not self.initialised:
            return None
        x, y = self.kf.x
        return Estimate(float(x), float(y), self.kf.P.copy(), self.seen)


class Perception:
    """Box and goal estimates from camera blobs and odometry; the task state from them."""

    def __init__(
        self, config: PerceptionConfig | None = None, discretiser: Discretiser | None = None
    ) -> None:
        self.config = config or PerceptionConfig()
        self.discretiser = discretiser or Discretiser()
        self._filters: dict[str, ObjectFilter] = {}
        self._last: Odometry | None = None
        self.reset()

    def reset(self) -> None:
        """Forget both objects (a new scene)."""
        self._filters = {"box": ObjectFilter(), "goal": ObjectFilter()}
        self._last = None

    def update(self, odom: Odometry, blobs: BlobList | None = None) -> None:
        """Grow the uncertainty by the motion since the last call, then fuse ``blobs`` (seen
        from the pose in ``odom``)."""
        self._predict(odom)
        cfg = self.config
        half_view = 0.5 * cfg.fov - cfg.edge_margin
        for blob in blobs.blobs if blobs is not None else ():
            if abs(blob.bearing) + 0.5 * blob.size >= half_view:
                continue
            z, r = self.measurement(odom, blob)
            self._filters[blob.colour].correct(z, r, cfg.gate, odom.stamp)

    def _predict(self, odom: Odometry) -> None:
        """Process noise for the odometry motion (and time) since the previous update."""
        last, self._last = self._last, odom
        if last is None:
            return
        cfg = self.config
        driven = math.hypot(odom.x - last.x, odom.y - last.y)
        turned = abs(wrap_angle(odom.theta - last.theta))
        elapsed = max(odom.stamp - last.stamp, 0.0)
        for colour, target in self._filters.items():
            if not target.initialised:
                continue
            x, y = target.kf.x
            distance = math.hypot(x - odom.x, y - odom.y)
            variance = (
                cfg.drift_rate * elapsed
                + cfg.drive_noise * driven
                + cfg.turn_noise * turned * distance * distance
            )
            if colour == "box" and distance < cfg.contact_distance:
                variance += cfg.box_contact_noise * driven
            target.grow(variance)

    def measurement(self, odom: Odometry, blob: Blob) -> tuple[np.ndarray, np.ndarray]:
        """A blob as a point (m, odometry frame) and its covariance (m^2), linearised.

        The camera sits at the robot's centre looking forward (``sim.sensors.CameraConfig``).
        """
        cfg = self.config
        angle = odom.theta + blob.bearing
        c, s = math.cos(angle), math.sin(angle)
        rng, spread = self._box_range(blob.size) if blob.colour == "box" else (blob.range, 0.0)
        z = np.array([odom.x + rng * c, odom.y + rng * s])
        sigma_r = math.hypot(cfg.range_sigma + cfg.range_sigma_per_metre * rng, spread)
        jacobian = np.array([[c, -rng * s], [s, rng * c]])
        polar = np.diag([sigma_r * sigma_r, cfg.bearing_sigma * cfg.bearing_sigma])
        return z, jacobian @ polar @ jacobian.T

    def _box_range(self, size: float) -> tuple[float, float]:
        """Range (m) to the box centre from its apparent width ``size`` (rad), and the
        standard deviation (m) of not knowing which way the square is turned.

        Face-on the width is the side and the centre lies half a side behind the face;
        corner-on it is the diagonal and the centre lies at the corners' depth. Whichever it
        is, the centre lies between those two ranges: take the middle, and the spread of a
        uniform distribution over the interval.
        """
        half = 0.5 * self.config.box_side
        tangent = math.tan(0.5 * max(size, 1e-4))
        face_on = half / tangent + half
        corner_on = math.sqrt(2.0) * half / tangent
        return 0.5 * (face_on + corner_on), abs(corner_on - face_on) / math.sqrt(12.0)

    @property
    def box(self) -> Estimate | None:
        """The box estimate (odometry frame), None until first seen."""
        return self._filters["box"].estimate()

    @property
    def goal(self) -> Estimate | None:
        """The goal estimate (odometry frame), None until first seen."""
        return self._filters["goal"].estimate()

    def located(self) -> bool:
        """Both objects seen and each known to within ``located_sigma``."""
        limit = self.config.located_sigma
        box, goal = self.box, self.goal
        return box is not None and goal is not None and box.sigma < limit and goal.sigma < limit

    def task_frame(self) -> TaskFrame:
        """The task frame (eq. 6) of the current estimates; ValueError if one is unseen."""
        box, goal = self.box, self.goal
        if box is None or goal is None:
            raise ValueError("the task frame needs both box and goal estimates")
        return TaskFrame.from_points(box.point, goal.point)

    def task_pose(self, odom: Odometry) -> tuple[float, float, float]:
        """The robot's pose (m, m, rad) in the task frame of the estimates."""
        return self.task_frame().pose(odom.x, odom.y, odom.theta)

    def state(self, odom: Odometry) -> int:
        """The robot's discrete state (0..431) from the estimates and odometry."""
        return self.discretiser.state(*self.task_pose(odom))

    def seed(self, colour: Colour, x: float, y: float, sigma: float, stamp: float) -> None:
        """Start an object's estimate at (x, y) (odometry frame) with std ``sigma`` (m).

        For benches and tests that place the robot without a search phase.
        """
        if colour not in self._filters:
            raise ValueError(f"colour must be 'box' or 'goal', got {colour!r}")
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise ValueError(f"sigma must be finite and > 0, got {sigma}")
        self._filters[colour].correct(np.array([x, y]), np.eye(2) * sigma * sigma, -1.0, stamp)
