"""The tcp error no estimator can beat with the simulated pose sensor (Go2 + Saber); prints it.

    python benchmarks/pose_sensor_floor.py [--seconds 600] [--lever 0.58] [--seed 0]

The bench scores the tcp against the truth in the sensor's odom frame, and that frame drifts
from the world by a random walk in x, y and yaw (:mod:`legs_f2f.sim.pose_sensor`). Whatever
the estimator, it learns the drift only from the sensor's samples, each ``latency_s`` old
and noisy: the drift of the last ``latency_s`` cannot be seen at all, and the older drift is
known only as well as the noise lets a filter average it.

This script simulates the best any estimator can do on a robot standing still:
for each drifting channel (x, y, yaw) the Kalman filter of a random walk measured with white
noise (the optimal linear estimator for Gaussian walk and noise), fed the samples at the
sensor's rate and delay, its estimate held to the current time (the walk has no mean). The
channels use the sensor's default settings (``PoseSensorConfig``). The tcp error is the x, y
error plus the yaw error times the lever from the base to the tcp (``--lever``; 0.58 m is the
horizontal base-to-tcp distance of the Go2 + Saber's nominal pose, where the bench works).
z, roll and pitch do not drift, so a filter averages their noise away and they add nothing
in the long run.

It prints the mean and median norm of that floor over ``--seconds`` of simulated time (and
its share from the latency alone, with noise-free samples), to compare with the bench's
hold and figure-8 error.
"""

from __future__ import annotations

import argparse

import numpy as np


def kalman_floor(
    sigma_walk: float,
    sigma_noise: float,
    rate_hz: float,
    latency_s: float,
    seconds: float,
    rng: np.random.Generator,
    eval_hz: float = 500.0,
) -> np.ndarray:
    """Error (estimate − truth) of the optimal estimate of one random-walk channel.

    Args:
        sigma_walk: walk intensity [unit/√s].
        sigma_noise: white noise of a sample, standard deviation [unit].
        rate_hz: sample rate [Hz].
        latency_s: capture -> delivery delay [s].
        seconds: simulated time [s].
        rng: the generator of the walk and the noise.
        eval_hz: rate at which the error is evaluated [Hz].

    Returns:
        (M,) errors at the evaluation ticks (after the first 10 s, once the filter settled).
    """
    dt = 1.0 / eval_hz
    n = int(seconds * eval_hz)
    truth = np.cumsum(rng.normal(0.0, sigma_walk * np.sqrt(dt), n))
    t = np.arange(n) * dt
    period = 1.0 / rate_hz
    caps = np.arange(0.0, seconds - latency_s, period)
    ci = np.minimum((caps / dt).round().astype(int), n - 1)
    z = truth[ci] + rng.normal(0.0, sigma_noise, len(ci))
    q, r = sigma_walk**2 * period, sigma_noise**2
    x, P = 0.0, 1.0  # a broad prior: the filter settles within a few seconds
    est = np.empty(len(ci))
    for k, zk in enumerate(z):
        P += q
        if r > 0:
            K = P / (P + r)
            x += K * (zk - x)
            P *= 1.0 - K
        else:
            x, P = zk, 0.0
        est[k] = x
    # the estimate a tick can use: that of the newest sample delivered by then, held
    deliver = caps + latency_s
    j = np.searchsorted(deliver, t, side="right") - 1
    ok = (j >= 0) & (t >= 10.0)
    return est[j[ok]] - truth[ok]


def floor(lever: float, seconds: float, seed: int, noise: bool = True) -> np.ndarray:
    """(M,) norm of the tcp error floor [m] (see the module docstring)."""
    from legs_f2f.sim.pose_sensor import PoseSensorConfig

    c = PoseSensorConfig()
    rng = np.random.default_rng(seed)
    pn, rn = (c.pos_noise_m, c.rot_noise_rad) if noise else (0.0, 0.0)
    args = (c.rate_hz, c.latency_s, seconds)
    ex = kalman_floor(c.drift_pos_m_per_sqrt_s, pn, *args, rng)
    ey = kalman_floor(c.drift_pos_m_per_sqrt_s, pn, *args, rng)
    eyaw = kalman_floor(c.drift_yaw_rad_per_sqrt_s, rn, *args, rng)
    m = min(len(ex), len(ey), len(eyaw))
    # the yaw error moves the tcp sideways by lever × angle (the tcp ahead of the base, on x)
    return np.hypot(ex[:m], ey[:m] + lever * eyaw[:m])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=600.0, help="simulated time [s]")
    ap.add_argument("--lever", type=float, default=0.58, help="base -> tcp, horizontal [m]")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args(argv)
    if not (a.seconds > 20.0 and 0.0 <= a.lever <= 2.0):
        ap.error("--seconds must exceed 20 s and --lever lie in [0, 2] m")
    from legs_f2f.sim.pose_sensor import PoseSensorConfig

    c = PoseSensorConfig()
    full = floor(a.lever, a.seconds, a.seed) * 1e3
    lat = floor(a.lever, a.seconds, a.seed, noise=False) * 1e3
    print(
        f"sensor: {c.rate_hz:g} Hz, {c.latency_s * 1e3:g} ms late, noise {c.pos_noise_m * 1e3:g} "
        f"mm / {c.rot_noise_rad * 1e3:g} mrad, drift {c.drift_pos_m_per_sqrt_s * 1e3:g} mm/√s "
        f"and {c.drift_yaw_rad_per_sqrt_s * 1e3:g} mrad/√s; lever {a.lever} m"
    )
    print(
        f"tcp error floor, optimal estimator, robot still: mean {full.mean():.2f} mm, "
        f"median {np.median(full):.2f} mm, p95 {np.percentile(full, 95):.2f} mm"
    )
    print(
        f"of which the latency alone (noise-free samples): mean {lat.mean():.2f} mm, "
        f"median {np.median(lat):.2f} mm"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
