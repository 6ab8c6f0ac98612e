"""The camera sensor of eq. (18): footprint-limited detection with a noisy bearing.

A target inside the footprint ``F(y)`` of the camera at pose ``y`` is missed with probability
``P_miss`` and otherwise measured as a bearing with Gaussian noise ``sigma``; outside it is never
seen. Two measurements (``measurement=``):

- ``"bearing2"`` (default): two angles in the camera frame (the ``camera.geometry`` convention),
  isotropic noise. At a known altitude one look fixes the ground position.
- ``"azimuth"``: one angle, the ground-plane azimuth from the aircraft to the target,
  ``atan2(east_t - east_a, north_t - north_a)`` in (-pi, pi] (from north, clockwise), the scalar
  ``z~ in R`` of eq. (18), a bearing-only sensor: one look fixes a line, not a point, and the
  position is triangulated from looks at different azimuths. The Gaussian is taken on the wrapped
  difference ``wrap(z - azimuth(x))`` (the mass beyond +-pi of a 2.5 deg sigma is nil, so the
  wrapped density is the plain normal one); sampled azimuths are wrapped into (-pi, pi].

Observations are ``None`` (looked, saw nothing) or an array (``obs_dim``,) of angles in radians
(2 for ``bearing2``, 1 for ``azimuth``); batched forms use (B, ``obs_dim``) with NaN rows empty.

Extensions (all off by default, giving eq. (18) exactly):
- ``false_alarm_prob``: per looked-at frame, when the target is not detected, a clutter detection
  appears with this probability, uniform over the image's bearing rectangle (``azimuth``: uniform
  over the circle, density 1 / 2 pi);
- ``attitude_sigma_rad``: attitude uncertainty, which adds to the bearing noise in quadrature
  (a small rotation error moves the bearing of a ground point by about the same angle);
- ``detection_range_m = (r_full, r_zero)``: a resolution-dependent probability of detection (the
  model the paper points to for monocular vision): ``(1 - P_miss)`` up to the slant range
  ``r_full``, falling linearly to 0 at ``r_zero``. A classifier that resolves the target less
  well far away then misses it there without the filter reading the miss as strong evidence
  that the target is absent;
- ``detection_tail = (p_tail, r_tail)`` (with a detection range): beyond ``r_zero`` and up to
  ``r_tail`` the target is still caught in a share ``p_tail`` of the frames it is in. A classifier
  that now and then finds a far car is not a clutter source: the rare far detection then moves
  the estimate (a uniform clutter density is ~1000 times below a target's bearing density), and
  the many far misses each remove only ``p_tail`` of a particle's weight.
- ``detection_correlation = c`` (frame to frame): a classifier that misses a far car in one frame
  tends to miss it in the next (its size and contrast change slowly), so a run of misses is not
  a run of independent looks. The outcomes are a two-state Markov chain with the stationary
  P_detect ``h`` and lag-one correlation ``c``: after a frame that saw nothing P_detect is
  ``h (1 - c)``, after one that saw the target ``h + c (1 - h)``. ``at(pose, previous)`` takes
  the previous frame's outcome (None: independent, eq. 18). The planner's looks stay independent.

``CameraSensor`` holds the parameters; ``CameraSensor.at(pose)`` gives the sensor at one pose,
which follows the tracking ``SensorModel`` interface (``log_likelihood(z, positions)`` and
``sample(positions, weights, rng)``) and also offers batched forms that the planner uses with
common random numbers (``predict``, ``log_likelihood_many``, ``sample_many``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from camera.geometry import CameraModel, Pose

N_UNIFORMS = 5  # per sampled observation: particle, miss, false alarm, 2 clutter angles
MEASUREMENTS = ("bearing2", "azimuth")


def ground_azimuth(position_ned: np.ndarray, points_ne: np.ndarray) -> np.ndarray:
    """Ground-plane azimuth (N,) from a camera position to ground points (N, 2): from north,
    clockwise (east positive), in (-pi, pi]."""
    p = np.asarray(points_ne, float).reshape(-1, 2)
    return np.arctan2(p[:, 1] - position_ned[1], p[:, 0] - position_ned[0])


def wrap_angle(a: np.ndarray) -> np.ndarray:
    """Angles wrapped into (-pi, pi]."""
    return np.pi - np.mod(np.pi - np.asarray(a, float), 2.0 * np.pi)


@dataclass(frozen=True)
class Prediction:
    """What the camera at one pose would see of each particle: ``inside`` F(y) (N,), the
    noise-free bearing (N, obs_dim) and the probability of missing it when inside."""

    inside: np.ndarray
    bearing: np.ndarray
    p_miss: np.ndarray | float  # per particle (N,) with a detection range, else P_miss


class CameraSensor:
    """Eq. (18) parameters plus the camera geometry; ``at(pose)`` binds a pose."""

    def __init__(
        self,
        camera: CameraModel,
        p_miss: float = 0.1,
        sigma_rad: float = math.radians(2.5),
        false_alarm_prob: float = 0.0,
        attitude_sigma_rad: float = 0.0,
        detection_range_m: tuple[float, float] | None = None,
        measurement: str = "bearing2",
        detection_tail: tuple[float, float] | None = None,
        detection_correlation: float = 0.0,
    ) -> None:
        if measurement not in MEASUREMENTS:
            raise ValueError(f"measurement must be one of {MEASUREMENTS}, got {measurement!r}")
        if not 0.0 <= p_miss < 1.0:
            raise ValueError(f"p_miss must be in [0, 1), got {p_miss}")
        if not sigma_rad > 0.0:
            raise ValueError(f"sigma_rad must be > 0, got {sigma_rad}")
        if not 0.0 <= false_alarm_prob < 1.0:
            raise ValueError(f"false_alarm_prob must be in [0, 1), got {false_alarm_prob}")
        if detection_range_m is not None:
            r_full, r_zero = (float(v) for v in detection_range_m)
            if not 0.0 <= r_full < r_zero:
                raise ValueError(
                    f"detection_range_m must be 0 <= full < zero range, got {detection_range_m}"
                )
            detection_range_m = (r_full, r_zero)
        if detection_tail is not None:
            p_tail, r_tail = (float(v) for v in detection_tail)
            if detection_range_m is None or not (0.0 <= p_tail < 1.0 and r_tail > r_zero):
                raise ValueError(
                    "detection_tail must be (p in [0, 1), range > the zero range) with a "
                    f"detection range, got {detection_tail}"
                )
            detection_tail = (p_tail, r_tail) if p_tail > 0.0 else None
        if not 0.0 <= detection_correlation < 1.0:
            raise ValueError(
                f"detection_correlation must be in [0, 1), got {detection_correlation}"
            )
        self.detection_correlation = float(detection_correlation)
        self.detection_range_m = detection_range_m
        self.detection_tail = detection_tail
        self.measurement = measurement
        self.obs_dim = 1 if measurement == "azimuth" else 2  # angles per observation
        self.camera = camera
        self.p_miss = float(p_miss)
        self.false_alarm_prob = float(false_alarm_prob)
        self.sigma = math.hypot(float(sigma_rad), float(attitude_sigma_rad))
        # bearing rectangle of the image (for uniform clutter): half-angles from the optics
        fx, fy = camera.K[0, 0], camera.K[1, 1]
        cx, cy = camera.K[0, 2], camera.K[1, 2]
        self.bearing_lo = np.array([-math.atan((cx + 0.5) / fx), -math.atan((cy + 0.5) / fy)])
        self.bearing_hi = np.array(
            [math.atan((camera.width - 0.5 - cx) / fx), math.atan((camera.height - 0.5 - cy) / fy)]
        )
        self.clutter_log_density = -float(np.log(np.prod(self.bearing_hi - self.bearing_lo)))
        if measurement == "azimuth":
            self.clutter_log_density = -math.log(2.0 * math.pi)

    def at(self, pose: Pose, previous: bool | None = None) -> PosedCameraSensor:
        """The sensor model with the camera at ``pose``; ``previous``: whether the frame before
        saw the target (None: not known, or frames taken as independent)."""
        return PosedCameraSensor(self, pose, None if self.detection_correlation == 0 else previous)

    def miss_probability_at(self, slant_m: np.ndarray) -> np.ndarray | float:
        """P(miss | inside the footprint) at slant ranges (any shape): P_miss without a
        detection range, else ``1 - (1 - P_miss) * ramp`` (the ramp with its tail)."""
        if self.detection_range_m is None:
            return self.p_miss
        r_full, r_zero = self.detection_range_m
        ramp = np.clip((r_zero - slant_m) / (r_zero - r_full), 0.0, 1.0)
        if self.detection_tail is not None:
            p_tail, r_tail = self.detection_tail
            ramp = np.maximum(ramp, np.where(slant_m <= r_tail, p_tail, 0.0))
        return 1.0 - (1.0 - self.p_miss) * ramp


class PosedCameraSensor:
    """Eq. (18) at one camera pose (a tracking ``SensorModel``)."""

    def __init__(self, sensor: CameraSensor, pose: Pose, previous: bool | None = None) -> None:
        self.sensor = sensor
        self.pose = pose
        self.previous = previous

    def predict(self, positions: np.ndarray) -> Prediction:
        """Footprint membership and noise-free bearings (N, obs_dim) of ground positions (N, 2)."""
        p = np.asarray(positions, float).reshape(-1, 2)
        cam = self.sensor.camera
        if self.sensor.measurement == "azimuth":
            inside = cam.in_footprint(self.pose, p)
            bearing = ground_azimuth(self.pose.position_ned, p)[:, None]
        else:  # one camera transform for both (the values of in_footprint, predicted_bearing)
            bearing, inside = cam.bearing_in_footprint(self.pose, p)
        return Prediction(inside, bearing, self.miss_probability(p))

    def miss_probability(self, positions: np.ndarray) -> np.ndarray | float:
        """P(miss | inside the footprint): P_miss, or (N,) by slant range with a detection range."""
        s = self.sensor
        if s.detection_range_m is None:
            pm = s.p_miss
        else:
            c = self.pose.position_ned
            d2 = (positions[:, 0] - c[0]) ** 2 + (positions[:, 1] - c[1]) ** 2 + c[2] ** 2
            pm = s.miss_probability_at(np.sqrt(d2))
        if self.previous is None:
            return pm
        hit, c = 1.0 - np.asarray(pm, float), s.detection_correlation
        hit = hit + c * (1.0 - hit) if self.previous else hit * (1.0 - c)
        return 1.0 - hit if np.ndim(hit) else float(1.0 - hit)

    def log_likelihood_many(self, pred: Prediction, zs: np.ndarray) -> np.ndarray:
        """log p(z | x) (B, N) for B observations ``zs`` (B, obs_dim) (a NaN row = empty
        observation) at the particles described by ``pred``."""
        s = self.sensor
        dim = s.obs_dim
        zs = np.asarray(zs, float).reshape(-1, dim)
        empty = np.isnan(zs[:, 0])
        pfa = s.false_alarm_prob
        out = np.empty((len(zs), len(pred.inside)))
        if np.any(empty):
            out[empty] = self._log_likelihood_empty(pred.inside, pred.p_miss)[None, :]
        with np.errstate(divide="ignore"):
            log_pm = np.log(pred.p_miss)  # scalar, or (N,) with a detection range
            log_hit = np.log1p(-np.asarray(pred.p_miss, float))
            if np.any(~empty):
                d = zs[~empty, None, :] - pred.bearing[None, :, :]
                if s.measurement == "azimuth":
                    d = wrap_angle(d)
                r2 = np.einsum("bnk,bnk->bn", d, d)
                log_norm = 0.5 * dim * math.log(2.0 * math.pi * s.sigma**2)  # dim 2: exact
                log_gauss = -0.5 * r2 / s.sigma**2 - log_norm
                log_det = log_hit + log_gauss
                if pfa > 0.0:
                    log_fa = math.log(pfa) + s.clutter_log_density
                    log_in = np.logaddexp(log_det, log_pm + log_fa)
                    out[~empty] = np.where(pred.inside[None, :], log_in, log_fa)
                else:
                    out[~empty] = np.where(pred.inside[None, :], log_det, -np.inf)
        return out

    def log_likelihood(self, z: np.ndarray | None, positions: np.ndarray) -> np.ndarray:
        """log p(z | x) (N,) of one observation (``None`` = looked, saw nothing)."""
        if z is None:  # looked, saw nothing: the footprint alone (no bearings), same values
            p = np.asarray(positions, float).reshape(-1, 2)
            inside = self.sensor.camera.in_footprint(self.pose, p)
            return self._log_likelihood_empty(inside, self.miss_probability(p))
        z = np.asarray(z, float).reshape(1, self.sensor.obs_dim)
        return self.log_likelihood_many(self.predict(positions), z)[0]

    def _log_likelihood_empty(self, inside: np.ndarray, p_miss: np.ndarray | float) -> np.ndarray:
        """log p(no detection | x) (N,): P_miss (1 - P_fa) inside the footprint, 1 - P_fa out."""
        log_no_fa = math.log1p(-self.sensor.false_alarm_prob)
        with np.errstate(divide="ignore"):
            return np.where(inside, np.log(p_miss) + log_no_fa, log_no_fa)

    def sample_many(
        self, pred: Prediction, weights: np.ndarray, uniforms: np.ndarray, normals: np.ndarray
    ) -> np.ndarray:
        """Draw B observations from eq. (11) (B, obs_dim) (NaN rows = empty) given particle
        weights (B, N) (rows normalised), ``uniforms`` (B, 5) in [0, 1) and ``normals``
        (B, obs_dim) (``azimuth``: the draw is wrapped into (-pi, pi]).

        The draws are a deterministic function of the random numbers, so the planner can share
        them across candidates (common random numbers): the particle is picked by inverting the
        weight CDF with ``uniforms[:, 0]``, missed if ``uniforms[:, 1] < P_miss``; without the
        target a clutter detection appears if ``uniforms[:, 2] < false_alarm_prob``.
        """
        s = self.sensor
        w = np.atleast_2d(np.asarray(weights, float))
        u = np.atleast_2d(np.asarray(uniforms, float))
        cdf = np.cumsum(w, axis=1)
        target = u[:, 0] * cdf[:, -1]
        idx = np.minimum((cdf < target[:, None]).sum(axis=1), w.shape[1] - 1)
        pm = np.broadcast_to(pred.p_miss, pred.inside.shape)
        detected = pred.inside[idx] & (u[:, 1] >= pm[idx])
        dim = s.obs_dim
        z = np.full((len(w), dim), np.nan)
        noise = np.asarray(normals, float).reshape(len(w), dim)
        z[detected] = pred.bearing[idx[detected]] + s.sigma * noise[detected]
        clutter = ~detected & (u[:, 2] < s.false_alarm_prob)
        if s.measurement == "azimuth":
            z[detected] = wrap_angle(z[detected])
            if np.any(clutter):
                z[clutter, 0] = math.pi - 2.0 * math.pi * u[clutter, 3]  # uniform on (-pi, pi]
        elif np.any(clutter):
            lo, hi = s.bearing_lo, s.bearing_hi
            z[clutter] = lo + u[clutter, 3:5] * (hi - lo)
        return z

    def sample(
        self, positions: np.ndarray, weights: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray | None:
        """One observation drawn from p(Z) = sum_i w_i p(Z | x_i) (eq. 11); None = empty."""
        w = np.asarray(weights, float)
        z = self.sample_many(
            self.predict(positions),
            w / w.sum(),
            rng.random((1, N_UNIFORMS)),
            rng.standard_normal((1, self.sensor.obs_dim)),
        )[0]
        return None if np.isnan(z[0]) else z
