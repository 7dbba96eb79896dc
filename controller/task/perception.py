"""Where the box and the goal are: one Kalman filter (filterpy) per object, in the odometry frame.

The paper estimates out-of-sight objects with a Bayesian filter. Here each object is a static
point ``(x, y)`` in the odometry frame. Its process noise is what makes a remembered position
go stale: odometry drifts as the robot drives and, above all, turns (a heading error of
``delta`` rad displaces an object ``d`` metres away by ``d * delta``), and the box may be
pushed while the robot is next to it. So the uncertainty of an object out of the camera's narrow
view grows with the robot's motion (and slowly with time). A camera blob (bearing, range) is
turned into a point with the robot's odometry pose, its covariance propagated through that
polar-to-Cartesian map (the linearised measurement), and fused by the standard KF update.
A blob cut off by the image edge keeps only what is still true of it (its inner edge; a box
filling the view is within a known range), a robot driving into the box pushes the estimate
ahead of it, and repeated measurements far outside the estimate's uncertainty (the box was
moved) restart the filter.

The learner's state is computed from these estimates, never from a simulator's truth.

filterpy does the measurement update, where its general matrix code earns its cost (and its
BLAS products set the results' last bits); the per-tick rest (process noise, reads, the gate)
runs on plain floats, the process noise of the ticks between two measurements added as one
predict step (see :class:`ObjectFilter`; the test that runs it beside filterpy's general path,
a predict every tick, finds them equal to 1e-12).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import msgspec
import numpy as np

from controller.task.calibration import SIMULATED_BASE, CalibratedOdometry, OdometryCalibration
from controller.task.discretiser import Discretiser
from controller.task.frame import TaskFrame, wrap_angle
from controller.task.odometry import StallConfig, TrustedOdometry
from interfaces.messages import Blob, BlobList, Odometry, SonarGeometry, SonarScan
from runtime.validation import check_positive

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
    goal_marker_width: float = 0.4
    """Diameter (m) of the goal's marker cylinder."""
    robot_radius: float = 0.18
    """Radius (m) of the robot's disc: the box's centre is never nearer than this plus half
    its side (the robot would overlap it), so a robot driving into the box pushes the
    estimate ahead of it..."""
    contact_memory: float = 0.5
    """...as long as the box was seen within this many seconds (a box not seen where the
    estimate says is probably not there)."""
    fov: float = math.radians(60.0)
    """The camera's horizontal field of view (rad)."""
    edge_margin: float = math.radians(4.0)
    """Blobs reaching within this (rad) of the image edge are cut off: their size (hence
    range) and centre are wrong, only the inner edge is true (see ``Perception._polar``)."""
    clipped_range_sigma: float = 1.0
    """Range standard deviation (m) of a cut-off blob: large enough to carry no range."""
    drift_rate: float = 1e-5
    """Variance growth (m^2/s) of every estimate per axis, robot standing still."""
    drive_noise: float = 4e-3
    """Variance growth (m^2 per metre driven) from odometry's distance and yaw drift."""
    turn_noise: float = 2e-2
    """Heading variance (rad^2 per radian turned) of odometry; it displaces an object by its
    distance times the heading error."""
    box_contact_noise: float = 5e-2
    """Extra box variance (m^2 per metre driven) while the robot is within
    ``contact_distance`` of it: it may be pushing it."""
    contact_distance: float = 0.5
    """Robot-to-box-centre distance (m) under which the robot may be pushing the box."""
    located_sigma: float = 0.2
    """Largest standard deviation (m) along any axis for an object to count as located."""
    fuse_interval: float = 0.15
    """Least time (s) between two fused measurements of one object. Frames of a 10 Hz camera
    from nearly the same viewpoint share their errors (the box's unknown turn, the image
    edge); fusing every one would make the filter overconfident, and cost time."""
    gate: float = 25.0
    """Squared Mahalanobis distance beyond which a measurement is an outlier."""
    restart_after: int = 3
    """Consecutive outliers after which the filter restarts at the latest (the box moved)."""
    stall_aware: bool = True
    """Take back odometry motion that the sonars contradict (:mod:`controller.task.odometry`):
    a robot pinned against a wall keeps its estimates where they were. The paper's task has
    no such check (False)."""
    stall: StallConfig = StallConfig()
    calibration: OdometryCalibration = SIMULATED_BASE
    """The base's odometry calibration (:mod:`controller.task.calibration`): the simulated
    base's by default; the paper's task (and an uncalibrated base) uses the identity."""

    def __post_init__(self) -> None:
        for name in self.__struct_fields__:
            value = getattr(self, name)
            if isinstance(value, float | int) and not isinstance(value, bool):
                check_positive(f"PerceptionConfig.{name}", value)
        if self.edge_margin >= 0.5 * self.fov:
            raise ValueError("PerceptionConfig.edge_margin must be less than half the fov")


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
        (a, b), (_, d) = self.covariance.tolist()
        return _top_sigma(a, b, d)

    @property
    def point(self) -> tuple[float, float]:
        """The position (x, y) in metres."""
        return self.x, self.y


class ObjectFilter:
    """A static 2D point tracked by a filterpy KalmanFilter (F = H = I).

    filterpy's ``update`` is the measurement step (about one tick in four: see
    ``PerceptionConfig.fuse_interval``), with its 2x2 innovation covariance inverted in closed
    form (:func:`_inverse2`). Everything else a tick does to an object runs on a plain-float
    copy of the state (``x``, ``P``), where numpy's per-call overhead on 2-vectors and 2x2
    matrices (about a microsecond per operation, thousands of ticks per second) was most of the
    in-process loop's cost; the filter's arrays are written from that copy before each
    ``update`` and the copy is read back after it:

    - Process noise is accumulated per tick and applied as one predict step when the estimate
      is next corrected, at a fraction of the cost of a predict every tick. With F = I that
      step is ``P += Q`` with Q = q I (x stays): element by element the additions filterpy's
      ``predict`` makes (``P[i][j] + Q[i][j]``, off-diagonal ``+ 0.0``). A read (position,
      sigma, the estimate) sees the predicted covariance but changes nothing: whether and how
      often anyone looks (the task's rules, a recording) never moves a result by a bit, so a
      recorded service run and an unrecorded in-process replay compute the same floats.
    - Reads (position, sigma, the gate's Mahalanobis distance) take the floats; an element of
      an array and the float read from it are the same IEEE double, and so is every
      elementwise ``+`` and ``-`` done either way.

    filterpy's own ``update`` stays: its matrix products run in BLAS, whose fused multiply-adds
    a closed form in Python cannot reproduce to the bit, so replacing it would change results
    in the last bits (and, rarely, a discrete state after them).
    """

    def __init__(self) -> None:
        # Imported here: filterpy imports scipy.stats (0.9 s), and every node that reads the
        # deployment file imports this module for its config structs, filters or not.
        from filterpy.kalman import KalmanFilter

        self.kf = KalmanFilter(dim_x=2, dim_z=2)
        self.kf.F = np.eye(2)
        self.kf.H = np.eye(2)
        self.kf.inv = _inverse2
        self.reset()

    def reset(self) -> None:
        """Forget the object (the first measurement will start the filter afresh)."""
        self.initialised = False
        self.seen = 0.0
        """Time (s) of the last measurement accepted."""
        self.fused = -math.inf
        """Time (s) of the last measurement offered (accepted or not)."""
        self._pending = 0.0
        """Process noise (m^2 per axis) added since the last correction, not yet in ``_p``."""
        self._outliers = 0
        # The float copy of kf.x and kf.P (row-major); kf's arrays are behind while _stale.
        self._x = self._y = 0.0
        self._p = (0.0, 0.0, 0.0, 0.0)
        self._stale = False

    @property
    def position(self) -> tuple[float, float]:
        """The estimated point (m); meaningful once ``initialised``."""
        return self._x, self._y

    def keep_away(self, x: float, y: float, distance: float) -> None:
        """Move the estimate radially out to ``distance`` (m) from (x, y) if it is nearer: a
        solid object cannot overlap the robot, so a robot driving into it pushes it ahead."""
        if not self.initialised:
            return
        ex, ey = self._x, self._y
        gap = math.hypot(ex - x, ey - y)
        if gap >= distance:
            return
        if gap < 1e-9:
            return
        scale = distance / gap
        self._x, self._y = x + (ex - x) * scale, y + (ey - y) * scale
        self._stale = True

    def grow(self, variance: float) -> None:
        """Add ``variance`` (m^2) per axis of process noise (applied lazily)."""
        if self.initialised:
            self._pending += variance

    def _predicted(self) -> tuple[float, float, float, float]:
        """The covariance after the pending predict step, ``P = F P F^T + Q`` with F = I and
        Q = pending * I (row-major), leaving the state as it is."""
        q = self._pending
        if q > 0.0:
            a, b, c, d = self._p
            return (a + q, b + 0.0, c + 0.0, d + q)
        return self._p

    def sigma(self) -> float | None:
        """The estimate's :attr:`Estimate.sigma` (m), None before the first measurement."""
        if not self.initialised:
            return None
        a, b, _, d = self._predicted()
        return _top_sigma(a, b, d)

    def correct(
        self, z: np.ndarray, r: np.ndarray, stamp: float, gate: float, restart_after: int
    ) -> None:
        """Fuse a point measurement ``z`` with covariance ``r``. A measurement beyond ``gate``
        (squared Mahalanobis distance) is dropped, unless it is the ``restart_after``-th such
        in a row: then the filter restarts there (the object really moved)."""
        self.fused = stamp
        if self.initialised:
            (zx, zy), ((ra, rb), (_, rd)) = z.tolist(), r.tolist()
            a, b, c, d = self._predicted()
            if _mahalanobis2(zx - self._x, zy - self._y, a + ra, b + rb, d + rd) <= gate:
                kf = self.kf
                if self._stale or self._pending > 0.0:
                    kf.x = np.array([self._x, self._y])
                    kf.P = np.array([[a, b], [c, d]])
                kf.update(z, R=r, H=kf.H)  # H given: z is already the (2,) vector it wants
                self._read_back()
                self.seen, self._outliers = stamp, 0
                return
            self._outliers += 1
            if self._outliers < restart_after:
                return
        self.kf.x = z.copy()
        self.kf.P = r.copy()
        self._read_back()
        self.initialised = True
        self.seen, self._outliers = stamp, 0

    def _read_back(self) -> None:
        """Take the float copy from the filter's arrays (after filterpy wrote them)."""
        self._x, self._y = self.kf.x.tolist()
        (a, b), (c, d) = self.kf.P.tolist()
        self._p = (a, b, c, d)
        self._pending = 0.0
        self._stale = False

    def estimate(self) -> Estimate | None:
        """The current estimate, or None before the first measurement."""
        if not self.initialised:
            return None
        a, b, c, d = self._predicted()
        return Estimate(self._x, self._y, np.array([[a, b], [c, d]]), self.seen)


def _top_sigma(a: float, b: float, d: float) -> float:
    """The largest standard deviation (m) of the covariance [[a, b], [b, d]] (m^2): the square
    root of its top eigenvalue."""
    half_trace, det = 0.5 * (a + d), a * d - b * b
    return math.sqrt(half_trace + math.sqrt(max(half_trace * half_trace - det, 0.0)))


def _inverse2(m: np.ndarray) -> np.ndarray:
    """The inverse of a 2x2 matrix in closed form (filterpy's ``KalmanFilter.inv``)."""
    (a, b), (c, d) = m.tolist()
    det = a * d - b * c
    if det == 0.0:
        raise np.linalg.LinAlgError("singular 2x2 matrix")
    return np.array([[d / det, -b / det], [-c / det, a / det]])


def _mahalanobis2(dx: float, dy: float, a: float, b: float, c: float) -> float:
    """``d^T S^-1 d`` for d = (dx, dy) and a symmetric 2x2 covariance S = [[a, b], [b, c]], in
    closed form."""
    det = a * c - b * b
    if det <= 0.0:
        return math.inf
    return (c * dx * dx - 2.0 * b * dx * dy + a * dy * dy) / det


class Perception:
    """Box and goal estimates from camera blobs and odometry; the task state from them."""

    def __init__(
        self, config: PerceptionConfig | None = None, discretiser: Discretiser | None = None
    ) -> None:
        self.config = config or PerceptionConfig()
        self.discretiser = discretiser or Discretiser()
        self._filters = {"box": ObjectFilter(), "goal": ObjectFilter()}
        self._last: Odometry | None = None
        self.calibrated = CalibratedOdometry(self.config.calibration)
        """The odometry corrected by the base's calibration (first, every tick)."""
        self.odometry = TrustedOdometry(self.config.stall)
        """The stall check of the odometry (used when ``stall_aware``)."""
        self.reset()

    def reset(self) -> None:
        """Forget both objects (a new scene)."""
        for target in self._filters.values():
            target.reset()
        self._last = None
        self.calibrated.reset()
        self.odometry.reset()

    @property
    def stalled(self) -> bool:
        """Whether the sonars say the robot is stalled while its odometry moves."""
        return self.odometry.stalled

    def update(
        self,
        odom: Odometry,
        blobs: BlobList | None = None,
        sonar: SonarScan | None = None,
        geometry: SonarGeometry | None = None,
    ) -> Odometry:
        """Grow the uncertainty by the motion since the last call, then fuse ``blobs`` (seen
        from the pose in ``odom``), at most one per object every ``fuse_interval``.

        Returns the odometry to act on: ``odom`` corrected by the base's calibration and
        (``stall_aware``) with the motion the sonars contradict taken back (``sonar`` read by
        a ring of ``geometry``). The
        estimates live in that corrected frame, so every later use of this tick's pose (the
        task state, the primitives, the push) must take the returned one."""
        odom = self.calibrated.update(odom)
        if self.config.stall_aware:
            odom = self.odometry.update(odom, sonar, geometry)
        self._predict(odom)
        cfg = self.config
        for blob in blobs.blobs if blobs is not None else ():
            target = self._filters[blob.colour]
            if target.initialised and odom.stamp - target.fused < cfg.fuse_interval:
                continue
            measured = self.measurement(odom, blob)
            if measured is not None:
                z, r = measured
                target.correct(z, r, odom.stamp, cfg.gate, cfg.restart_after)
        return odom

    def corrected(self, odom: Odometry) -> Odometry:
        """The pose ``odom`` is at in the estimates' frame (calibrated, and with the motion
        the sonars contradicted taken back), without updating anything: for a caller between
        two updates, such as where a primitive starts."""
        odom = self.calibrated.corrected(odom)
        return self.odometry.corrected(odom) if self.config.stall_aware else odom

    def _predict(self, odom: Odometry) -> None:
        """Process noise for the odometry motion (and time) since the previous update."""
        last, self._last = self._last, odom
        if last is None:
            return
        cfg = self.config
        ox, oy = odom.x, odom.y
        driven = math.hypot(ox - last.x, oy - last.y)
        turned = abs(wrap_angle(odom.theta - last.theta))
        elapsed = max(odom.stamp - last.stamp, 0.0)
        # The terms shared by both objects, evaluated as the sum below always was: left to
        # right, ``(drift + drive) + turn * distance * distance``.
        motion = cfg.drift_rate * elapsed + cfg.drive_noise * driven
        turning = cfg.turn_noise * turned
        box = self._filters["box"]
        for target in self._filters.values():
            if not target.initialised:
                continue
            x, y = target.position
            distance = math.hypot(x - ox, y - oy)
            variance = motion + turning * distance * distance
            if target is box and distance < cfg.contact_distance:
                variance += cfg.box_contact_noise * driven
            target.grow(variance)
        if odom.stamp - box.seen <= cfg.contact_memory:
            box.keep_away(odom.x, odom.y, cfg.robot_radius + 0.5 * cfg.box_side)

    def measurement(self, odom: Odometry, blob: Blob) -> tuple[np.ndarray, np.ndarray] | None:
        """A blob as a point (m, odometry frame) and its covariance (m^2), linearised through
        the polar-to-Cartesian map; None when the blob says nothing usable yet.

        The camera sits at the robot's centre looking forward (``sim.sensors.CameraConfig``).
        """
        polar = self._polar(odom, blob)
        if polar is None:
            return None
        rng, sigma_r, bearing, sigma_b = polar
        angle = odom.theta + bearing
        c, s = math.cos(angle), math.sin(angle)
        z = np.array([odom.x + rng * c, odom.y + rng * s])
        # J diag(sigma_r^2, sigma_b^2) J^T with J = [[c, -rng s], [s, rng c]], in closed form
        vr, vt = sigma_r * sigma_r, (rng * sigma_b) ** 2
        xy = (vr - vt) * c * s
        return z, np.array([[vr * c * c + vt * s * s, xy], [xy, vr * s * s + vt * c * c]])

    def _polar(self, odom: Odometry, blob: Blob) -> tuple[float, float, float, float] | None:
        """Range (m), bearing (rad) and their standard deviations (m, rad) of a blob.

        A whole blob: range from its apparent size. A blob cut off at both image edges is a box
        filling the view: its face is nearer than the distance at which it exactly fills the
        view, and no nearer than touching the robot. A blob cut off at one edge has one true
        edge, the inner one; the object's centre lies half its angular width (at the current
        estimate's range) beyond it; the range is the estimate's, ``clipped_range_sigma``. It
        says nothing about an object not seen before.
        """
        cfg = self.config
        half_view = 0.5 * cfg.fov - cfg.edge_margin
        low, high = blob.bearing - 0.5 * blob.size, blob.bearing + 0.5 * blob.size
        cut_low, cut_high = low <= -half_view, high >= half_view
        if not (cut_low or cut_high):
            rng, spread = self._box_range(blob.size) if blob.colour == "box" else (blob.range, 0.0)
            sigma_r = math.hypot(cfg.range_sigma + cfg.range_sigma_per_metre * rng, spread)
            return rng, sigma_r, blob.bearing, cfg.bearing_sigma
        half = 0.5 * cfg.box_side
        if blob.colour == "box" and cut_low and cut_high:
            nearest = cfg.robot_radius + half
            farthest = half / math.tan(0.5 * cfg.fov) + half
            return 0.5 * (nearest + farthest), 0.5 * (farthest - nearest), 0.0, cfg.bearing_sigma
        known = self._filters[blob.colour]
        if not known.initialised or (cut_low and cut_high):
            return None
        x, y = known.position
        rng = max(math.hypot(x - odom.x, y - odom.y), cfg.robot_radius + half)
        if blob.colour == "box":  # half width between face-on (half) and corner-on (diagonal)
            narrow, wide = math.atan(half / rng), math.atan(min(math.sqrt(2.0) * half / rng, 10.0))
        else:
            narrow = wide = math.asin(min(0.5 * cfg.goal_marker_width / rng, 1.0))
        offset = 0.5 * (narrow + wide)
        bearing = high - offset if cut_low else low + offset
        sigma_b = math.hypot(cfg.bearing_sigma, 0.5 * (wide - narrow))
        return rng, cfg.clipped_range_sigma, bearing, sigma_b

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
        return not self.uncertain(self.config.located_sigma)

    def uncertain(self, sigma: float) -> bool:
        """Whether an object is unseen or known less well than ``sigma`` (m) along any axis."""
        box, goal = self._filters["box"].sigma(), self._filters["goal"].sigma()
        return box is None or goal is None or max(box, goal) > sigma

    def goal_hidden(self, odom: Odometry) -> bool:
        """Whether the estimated box stands between the robot and the estimated goal, so the
        camera cannot see the goal marker from here: the goal farther than the box, in a
        direction within the box's angular half-width (its half-diagonal) of the box's. A
        look near region "A", behind the box, sees no goal, and its turning only makes the
        goal's estimate worse (in the simulator 283 looks in a row, the goal's sigma growing
        from 0.6 to 1.9 m)."""
        box, goal = self._filters["box"], self._filters["goal"]
        if not (box.initialised and goal.initialised):
            return False
        (bx, by), (gx, gy) = box.position, goal.position
        to_box = math.hypot(bx - odom.x, by - odom.y)
        to_goal = math.hypot(gx - odom.x, gy - odom.y)
        half_diagonal = self.config.box_side / math.sqrt(2.0)
        if to_goal <= to_box or to_box <= half_diagonal:
            return to_box <= half_diagonal
        apart = wrap_angle(
            math.atan2(gy - odom.y, gx - odom.x) - math.atan2(by - odom.y, bx - odom.x)
        )
        return abs(apart) < math.asin(half_diagonal / to_box)

    def task_frame(self) -> TaskFrame:
        """The task frame (eq. 6) of the current estimates; ValueError if one is unseen."""
        box, goal = self.box, self.goal
        if box is None or goal is None:
            raise ValueError("the task frame needs both box and goal estimates")
        return TaskFrame.from_points(box.point, goal.point)

    def task_pose(self, odom: Odometry) -> tuple[float, float, float]:
        """The robot's pose (m, m, rad) in the task frame of the estimates."""
        return self.task_frame().pose(odom.x, odom.y, odom.theta)

    def state(self, odom: Odometry, previous: int | None = None) -> int:
        """The robot's discrete state (0..431) from the estimates and odometry (``previous``:
        the last ``turn`` state, for region "A"'s hysteresis, see :meth:`Discretiser.state`)."""
        return self.discretiser.state(*self.task_pose(odom), previous)

    def seed(self, colour: Colour, x: float, y: float, sigma: float, stamp: float) -> None:
        """Start an object's estimate at (x, y) (odometry frame) with std ``sigma`` (m).

        For benches and tests that place the robot without a search phase.
        """
        if colour not in self._filters:
            raise ValueError(f"colour must be 'box' or 'goal', got {colour!r}")
        if not (math.isfinite(sigma) and sigma > 0.0):
            raise ValueError(f"sigma must be finite and > 0, got {sigma}")
        self._filters[colour].correct(np.array([x, y]), np.eye(2) * sigma * sigma, stamp, -1.0, 1)
