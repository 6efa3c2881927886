"""The batched Kalman filters give filterpy's KalmanFilter numbers for the same F/H/Q/R."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from inference.tracking import BatchKalman, constant_velocity_model, static_model


def _reference(model, z0: np.ndarray) -> KalmanFilter:
    kf = KalmanFilter(dim_x=model.dim, dim_z=2)
    kf.F, kf.H, kf.Q, kf.R = model.F.copy(), model.H.copy(), model.Q.copy(), model.R.copy()
    kf.P = model.P0.copy()
    kf.x = np.zeros((model.dim, 1))
    kf.x[:2, 0] = z0
    return kf


def _compare(model, steps: int = 40, n: int = 3, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    z0 = rng.normal(size=(n, 2))
    ours = BatchKalman(model)
    ours.add(z0)
    refs = [_reference(model, z0[i]) for i in range(n)]
    for t in range(steps):
        ours.predict()
        for r in refs:
            r.predict()
        # some filters get a measurement, others are occluded this frame
        seen = np.flatnonzero(rng.random(n) < 0.7)
        z = rng.normal(size=(len(seen), 2)) + t * 0.05
        ours.update(seen, z)
        for k, i in enumerate(seen):
            refs[i].update(z[k].reshape(2, 1))
        for i, r in enumerate(refs):
            np.testing.assert_allclose(ours.x[i], r.x[:, 0], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(ours.P[i], r.P, rtol=1e-9, atol=1e-12)


def test_constant_velocity_filter_matches_filterpy() -> None:
    _compare(constant_velocity_model(dt=1 / 15, accel_std=2.0, meas_std=0.1, init_pos_std=0.1, init_vel_std=1.5))


def test_static_filter_matches_filterpy() -> None:
    _compare(static_model(drift_std=0.01, meas_std=0.1, init_pos_std=0.1), seed=1)


def test_model_matrices_are_constant_velocity() -> None:
    m = constant_velocity_model(0.1, 1.0, 0.1, 0.1, 1.0)
    x = np.array([1.0, 2.0, 3.0, -4.0])
    np.testing.assert_allclose(m.F @ x, [1.3, 1.6, 3.0, -4.0])
    # Q is filterpy's discrete white-noise block per axis (same convention)
    from filterpy.common import Q_discrete_white_noise

    q1 = Q_discrete_white_noise(dim=2, dt=0.1, var=1.0)
    np.testing.assert_allclose(m.Q[np.ix_([0, 2], [0, 2])], q1)


def test_per_measurement_noise_matches_filterpy() -> None:
    # each detection carries its own R (noise growing with its range): filterpy's update(z, R)
    model = constant_velocity_model(dt=0.1, accel_std=2.0, meas_std=0.1, init_pos_std=0.1, init_vel_std=1.5)
    rng = np.random.default_rng(3)
    z0 = rng.normal(size=(2, 2))
    ours = BatchKalman(model)
    ours.add(z0)
    refs = [_reference(model, z0[i]) for i in range(2)]
    for t in range(30):
        ours.predict()
        for r in refs:
            r.predict()
        z = rng.normal(size=(2, 2)) + t * 0.1
        std = rng.uniform(0.1, 0.8, 2)
        ours.update(np.arange(2), z, std[:, None, None] ** 2 * np.eye(2))
        for i, r in enumerate(refs):
            r.update(z[i].reshape(2, 1), R=np.eye(2) * std[i] ** 2)
            np.testing.assert_allclose(ours.x[i], r.x[:, 0], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(ours.P[i], r.P, rtol=1e-9, atol=1e-12)
