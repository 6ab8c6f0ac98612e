"""The planner's camera: K looks per horizon step, each at its own pose along the candidate's path.

The live camera gives ``rate_hz x dt`` frames per control step, each with its own footprint, so a
horizon step of the planner holds ``frames_per_step`` looks (``planning.rhc``): the poses of a
rollout flown in ``dt / K`` sub-steps (``platform.rollout``), the last at the step's end. A
sampled observation sequence draws one target per step (the particle pick, shared by the K
looks: the joint predictive ``sum_i w_i prod_j p(z_j | x_i)``) and one eq. (18) draw per look
(miss, bearing noise, clutter); the update is the sum of the K looks' log-likelihoods, i.e. K
sequential one-look filter updates of the particles where the target is at the step's end.

``looks_log_likelihood`` is the reference: each look is the sensor's own ``predict``,
``sample_many`` and ``log_likelihood_many``. ``LookBatch`` computes the same for many looks at
once: the footprint test and bearings of every particle from every look's camera (the level-pitch
body's, or with the rollout's gimbal attitudes, ``planning.gimbal_model``, the gimbal frame's) as
array operations, and, for the two-angle sensor without clutter, the summed Gaussian terms as matrix
products (``|z - b|^2 = |z|^2 - 2 z.b + |b|^2`` over the looks that saw something), or, with
clutter (``false_alarm_prob > 0``: a detection inside the footprint is the target's or clutter,
``logaddexp``), one pass over the detecting looks (compiled with numba when installed). Other
sensor settings (the azimuth sensor, lens distortion, ``p_miss = 0``) fall back to the reference.
Pure array code.
"""

from __future__ import annotations

import math

import numpy as np

try:  # the compiled clutter terms (the ``fast`` extra); the numpy loop below is the reference
    import numba
except ImportError:  # pragma: no cover
    numba = None
from camera.geometry import gimbal_mount_bases
from companion.planning.candidates import pose_at
from companion.planning.platform import Rollout, wrap_angle
from companion.tracking.camera_sensor import CameraSensor


def looks_log_likelihood(
    sensor_model: CameraSensor,
    looks: Rollout,
    ci: int,
    k: int,
    kl: int,
    x_looks: np.ndarray,
    w: np.ndarray,
    uniforms: np.ndarray,
    normals: np.ndarray,
    j0: int = 0,
    j1: int | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate ``ci``'s step ``k`` seen by its looks ``j0 .. j1 - 1`` of ``kl`` (poses ``k kl +
    j`` of ``looks``; the particles at ``x_looks[j]`` (K, N, 2) at look ``j``) for S samples:
    each sample's observations (J, S, obs_dim), drawn from the particles with weights ``w``
    (S, N) (rows normalised) by ``uniforms`` (S, K, 5) and ``normals`` (S, K, obs_dim), one
    target per sample (the pick ``uniforms[:, :, 0]``, equal across the looks), the summed
    log-likelihood (S, N) of those observations (the updates of sequential looks), and which
    samples saw nothing in any of them. The reference."""
    j1 = kl if j1 is None else j1
    ll = np.zeros(w.shape)
    empty = np.ones(len(w), bool)
    zs = []
    for j in range(j0, j1):
        sensor = sensor_model.at(pose_at(looks, ci, k * kl + j))
        pred = sensor.predict(x_looks[j])
        z = sensor.sample_many(pred, w, uniforms[:, j], normals[:, j])
        ll = ll + sensor.log_likelihood_many(pred, z)
        empty &= np.isnan(z[:, 0])
        zs.append(z)
    return ll, empty, np.stack(zs) if zs else np.zeros((0, len(w), sensor_model.obs_dim))


class LookBatch:
    """The looks of every candidate at one horizon step, predicted at once: ``inside`` (C, K, N),
    ``bearing`` (C, K, N, 2) and ``p_miss`` (C, K, N) of the particles ``x`` from each look's
    camera. ``supported(sensor)`` says when the batch applies (else use the reference)."""

    @staticmethod
    def supported(sensor: CameraSensor) -> bool:
        cam = sensor.camera
        return (
            sensor.measurement == "bearing2"
            and sensor.p_miss > 0.0
            and cam.dist.size == 0
            and cam.K[0, 1] == 0.0
        )

    def __init__(
        self,
        sensor: CameraSensor,
        looks: Rollout,
        rows: np.ndarray,
        k: int,
        kl: int,
        x_looks: np.ndarray,
    ) -> None:
        self.sensor = sensor
        cam = sensor.camera
        m = k * kl + np.arange(kl)
        north = looks.north[np.ix_(rows, m)].ravel()
        east = looks.east[np.ix_(rows, m)].ravel()
        yaw = looks.yaw[np.ix_(rows, m)].ravel()
        roll = looks.roll[np.ix_(rows, m)].ravel()
        alt = float(looks.altitude_m)
        if looks.gimbal_pitch is not None and looks.gimbal_yaw is not None:
            # a gimbal look: the mount sits in the gimbal frame (``CameraModel.mount_base``)
            pitch = looks.gimbal_pitch[np.ix_(rows, m)].ravel()
            yaw_earth = wrap_angle(looks.gimbal_yaw[np.ix_(rows, m)].ravel() + yaw)
            base = gimbal_mount_bases(pitch, yaw_earth)  # (P, 3, 3)
        else:
            if cam.stabilise != "none":
                roll = np.zeros_like(roll)
            # world -> camera: R = R_cam_body @ (Rz(yaw) Rx(roll)).T for level-pitch poses
            cy, sy, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(roll), np.sin(roll)
            zero = np.zeros_like(yaw)
            base = np.stack(
                [
                    np.stack([cy, -sy * cr, sy * sr], axis=-1),
                    np.stack([sy, cy * cr, -cy * sr], axis=-1),
                    np.stack([zero, sr, cr], axis=-1),
                ],
                axis=-2,
            )  # (P, 3, 3)
        rot = np.einsum("ij,pkj->pik", cam.R_cam_body, base)
        centre = np.stack([north, east, np.full_like(north, -alt)], axis=-1)
        t = -np.einsum("pij,pj->pi", rot, centre)
        n = np.tile(x_looks[:, :, 0], (len(rows), 1))  # (P, N): look j's particles
        e = np.tile(x_looks[:, :, 1], (len(rows), 1))
        xc, yc, zc = (
            rot[:, i, 0, None] * n + rot[:, i, 1, None] * e + t[:, i, None] for i in range(3)
        )
        fx, fy, cx0, cy0 = cam.K[0, 0], cam.K[1, 1], cam.K[0, 2], cam.K[1, 2]
        u, v = fx * xc, fy * yc
        dn = n - north[:, None]
        de = e - east[:, None]
        d2 = dn * dn + de * de
        inside = (
            (zc > 1e-9)
            & (u >= -(cx0 + 0.5) * zc)
            & (u <= (cam.width - 0.5 - cx0) * zc)
            & (v >= -(cy0 + 0.5) * zc)
            & (v <= (cam.height - 0.5 - cy0) * zc)
            & (d2 <= cam.footprint_max_range_m**2)
        )
        if alt <= 0.0:
            inside[:] = False
        shape = (len(rows), kl, x_looks.shape[1])
        self.inside = inside.reshape(shape)
        # camera coordinates; the bearings are taken where a look saw something (``_bearing``)
        self._xyz = tuple(a.reshape(shape) for a in (xc, yc, zc))
        if sensor.detection_range_m is None:
            pm = np.full(shape, sensor.p_miss)
        else:
            pm = sensor.miss_probability_at(np.sqrt(d2 + alt * alt)).reshape(shape)
        self.p_miss = pm

    def log_likelihood(
        self,
        g: int,
        w: np.ndarray,
        uniforms: np.ndarray,
        normals: np.ndarray,
        j0: int = 0,
        j1: int | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``looks_log_likelihood`` for row ``g`` of the batch and its looks ``j0 .. j1 - 1``:
        (ll (S, N), empty (S,), zs (J, S, 2)) from the same random numbers, the Gaussian sums as
        matrix products."""
        z, seen = self.draw(g, w, uniforms, normals)
        looks = slice(j0, j1)
        ll = self.summed(g, z, seen, j0, j1)
        return ll, ~seen[:, looks].any(axis=1), z[:, looks].transpose(1, 0, 2)

    def _bearing(
        self, g: int, looks: slice | np.ndarray, particles: np.ndarray | None
    ) -> np.ndarray:
        """Bearing angles (J, M, 2) of row ``g``'s looks ``looks`` to the particles
        ``particles`` (None: all), in the camera frame as ``predicted_bearing``."""
        xc, yc, zc = (a[g, looks] for a in self._xyz)
        if particles is not None:
            xc, yc, zc = xc[:, particles], yc[:, particles], zc[:, particles]
        return np.stack([np.arctan2(xc, zc), np.arctan2(yc, zc)], axis=-1)

    def draw(
        self, g: int, w: np.ndarray, uniforms: np.ndarray, normals: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Row ``g``'s observations (S, K, 2) (NaN: nothing seen) and which looks saw something
        (S, K): one target pick per sample (``sample_many``'s, shared by the looks), each look's
        own miss, bearing noise and clutter draws."""
        inside, pm = self.inside[g], self.p_miss[g]
        sigma = self.sensor.sigma
        n = w.shape[1]
        cdf = np.cumsum(w, axis=1)
        target = uniforms[:, 0, 0] * cdf[:, -1]
        idx = np.minimum((cdf < target[:, None]).sum(axis=1), n - 1)  # (S,)
        det = inside[:, idx].T & (uniforms[:, :, 1] >= pm[:, idx].T)  # (S, K)
        z = self._bearing(g, slice(None), idx).transpose(1, 0, 2) + sigma * normals  # (S, K, 2)
        z = np.where(det[:, :, None], z, np.nan)
        clutter = ~det & (uniforms[:, :, 2] < self.sensor.false_alarm_prob)
        if np.any(clutter):
            lo, hi = self.sensor.bearing_lo, self.sensor.bearing_hi
            z[clutter] = lo + uniforms[:, :, 3:5][clutter] * (hi - lo)
        return z, det | clutter

    def summed(
        self, g: int, z: np.ndarray, seen: np.ndarray, j0: int = 0, j1: int | None = None
    ) -> np.ndarray:
        """The summed log-likelihood (S, N) of row ``g``'s observations ``z`` (S, K, 2) of
        looks ``j0 .. j1 - 1`` (``seen`` (S, K): which saw something)."""
        looks = slice(j0, j1)
        inside, pm = self.inside[g, looks], self.p_miss[g, looks]
        z, seen = z[:, looks], seen[:, looks]
        sigma = self.sensor.sigma
        s_n = z.shape[0]
        n = inside.shape[1]
        pfa = self.sensor.false_alarm_prob
        seen_f = seen.astype(float)
        log_no_fa = math.log1p(-pfa)
        log_empty = np.where(inside, np.log(pm), 0.0) + log_no_fa  # (K, N)
        ll = (1.0 - seen_f) @ log_empty
        log_norm = math.log(2.0 * math.pi * sigma**2)  # two angles: 0.5 dim log(2 pi s^2)
        with np.errstate(divide="ignore"):  # P_miss 1 (beyond the detection range): -inf
            log_hit = np.log1p(-pm)
        used = np.flatnonzero(seen.any(axis=0))  # the looks with something seen
        if len(used) == 0:
            return ll
        bearing = np.zeros((inside.shape[0], n, 2))
        bearing[used] = self._bearing(g, j0 + used, None)
        if pfa == 0.0:
            # a detection rules out the particles outside the footprint and those it cannot
            # detect (a gimbal's footprint reaches past the detection range)
            hit = inside & (pm < 1.0)
            ll += seen_f @ np.where(hit, log_hit, 0.0)
            zd = np.where(seen[:, :, None], z, 0.0)
            cross = zd.reshape(s_n, -1) @ bearing.transpose(0, 2, 1).reshape(-1, n)
            r2 = np.sum(zd * zd, axis=(1, 2))[:, None] - 2.0 * cross
            r2 += seen_f @ np.sum(bearing * bearing, axis=2)
            ll += -0.5 * r2 / sigma**2 - seen_f.sum(axis=1)[:, None] * log_norm
            ll[seen_f @ (~hit).astype(float) > 0.0] = -np.inf
        else:
            log_fa = math.log(pfa) + self.sensor.clutter_log_density
            s_i, k_i = np.nonzero(seen)
            args = (s_i, k_i, z, inside, bearing, log_hit, np.log(pm) + log_fa)
            (_clutter_terms if numba is not None else clutter_terms_numpy)(
                *args, sigma, log_norm, log_fa, ll
            )
        return ll


def clutter_terms_numpy(
    s_i: np.ndarray,
    k_i: np.ndarray,
    z: np.ndarray,
    inside: np.ndarray,
    bearing: np.ndarray,
    log_hit: np.ndarray,
    log_miss_fa: np.ndarray,
    sigma: float,
    log_norm: float,
    log_fa: float,
    out: np.ndarray,
) -> None:
    """Adds to ``out[s]`` (S, N) the log-likelihood of each detecting look ``(s_i, k_i)``'s
    observation with clutter: inside the footprint ``logaddexp(log_hit + Gaussian, log P_miss +
    log_fa)`` (the target's or clutter), outside ``log_fa``. The reference of the compiled loop."""
    for s, k in zip(s_i, k_i, strict=True):
        d = z[s, k][None, :] - bearing[k]
        log_det = log_hit[k] - 0.5 * np.sum(d * d, axis=1) / sigma**2 - log_norm
        out[s] += np.where(inside[k], np.logaddexp(log_det, log_miss_fa[k]), log_fa)


if numba is not None:

    @numba.njit(cache=True, fastmath=False)
    def _clutter_terms(
        s_i, k_i, z, inside, bearing, log_hit, log_miss_fa, sigma, log_norm, log_fa, out
    ):
        inv = 0.5 / (sigma * sigma)
        n = out.shape[1]
        for m in range(len(s_i)):
            s, k = s_i[m], k_i[m]
            z0, z1 = z[s, k, 0], z[s, k, 1]
            for i in range(n):
                if inside[k, i]:
                    d0 = z0 - bearing[k, i, 0]
                    d1 = z1 - bearing[k, i, 1]
                    a = log_hit[k, i] - inv * (d0 * d0 + d1 * d1) - log_norm
                    b = log_miss_fa[k, i]
                    hi = a if a > b else b
                    lo = b if a > b else a
                    out[s, i] += hi + math.log1p(math.exp(lo - hi))
                else:
                    out[s, i] += log_fa
