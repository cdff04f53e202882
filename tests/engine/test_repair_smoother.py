"""engine.repair.smoother: its Gaussian posterior equals the Kalman/RTS smoother of the
Matern-3/2 state-space model (an exact oracle), its 95 % intervals cover about 95 % on synthetic
data whose noise is known (statistical, seeded), and what it leaves missing."""

import numpy as np
from scipy.linalg import cholesky, expm

from engine.repair import RepairOptions
from engine.repair.smoother import fit_noise, gp_posterior, matern32, smoother


def rts_matern32(z, observed, r, s2, length, frames):
    """Kalman filter + RTS smoother of e (Matern-3/2: d[e, e'] = A [e, e'] dt + noise) observed
    with white noise r at ``observed`` frames: the smoothed mean and variance of e + v."""
    lam = np.sqrt(3.0) / length
    A = np.array([[0.0, 1.0], [-(lam**2), -2 * lam]])
    P_inf = np.diag([s2, lam**2 * s2])
    F = expm(A)  # one frame
    Q = P_inf - F @ P_inf @ F.T
    H = np.array([[1.0, 0.0]])
    seen = np.zeros(frames, dtype=bool)
    seen[observed] = True
    m, P = np.zeros(2), P_inf.copy()
    means, covs, preds = [], [], []
    for t in range(frames):
        if t > 0:
            m, P = F @ m, F @ P @ F.T + Q
        preds.append((m.copy(), P.copy()))
        if seen[t]:
            S = (H @ P @ H.T)[0, 0] + r
            K = (P @ H.T)[:, 0] / S
            m = m + K * (z[t] - m[0])
            P = P - np.outer(K, H @ P)
        means.append(m.copy())
        covs.append(P.copy())
    ms, Ps = means[-1], covs[-1]
    out_m, out_v = np.zeros(frames), np.zeros(frames)
    out_m[-1], out_v[-1] = ms[0], Ps[0, 0]
    for t in range(frames - 2, -1, -1):
        m_pred, P_pred = preds[t + 1]
        G = covs[t] @ F.T @ np.linalg.inv(P_pred)
        ms = means[t] + G @ (ms - m_pred)
        Ps = covs[t] + G @ (Ps - P_pred) @ G.T
        out_m[t], out_v[t] = ms[0], Ps[0, 0]
    return out_m, out_v + r


def test_gaussian_posterior_equals_the_rts_smoother_of_the_state_space_model():
    rng = np.random.default_rng(0)
    frames = 120
    observed = np.setdiff1d(np.arange(frames), np.arange(40, 75))
    z = np.full(frames, np.nan)
    z[observed] = rng.normal(size=observed.size)
    gap = np.arange(40, 75)
    mean, var = gp_posterior(z, observed, gap, 0.01, 2.0, 12.0)
    rts_mean, rts_var = rts_matern32(z, observed, 0.01, 2.0, 12.0, frames)
    np.testing.assert_allclose(mean, rts_mean[gap], atol=1e-9)
    np.testing.assert_allclose(var, rts_var[gap], atol=1e-9)


def matern_draws(rng, frames, s2, length, count):
    tau = np.arange(frames, dtype=float)
    K = matern32(tau[:, None] - tau[None, :], s2, length) + 1e-12 * np.eye(frames)
    return cholesky(K, lower=True) @ rng.normal(size=(frames, count))


def test_noise_fit_recovers_a_known_process():
    rng = np.random.default_rng(1)
    frames = 2000
    z = matern_draws(rng, frames, 4.0, 20.0, 1)[:, 0] + rng.normal(scale=0.1, size=frames)
    r, s2, length = fit_noise(z, 80)
    assert 0.5 * 4.0 < s2 < 2.0 * 4.0
    assert 10.0 < length < 40.0
    assert r < 0.1


def synthetic_capture(rng, frames=400):
    """Seven markers within ~0.2 m of each other moving with a common path, each adding its
    own linear map of three smooth latent signals; the target (marker 6) adds a Matern-3/2
    error (3 mm, 25 frames): the smoother's own model. 0.3 mm white noise everywhere."""
    t = np.arange(frames) / 100.0
    latent = np.stack([np.sin(2.1 * t), np.cos(1.3 * t + 0.4), np.sin(0.7 * t) ** 2], -1)
    path = np.stack([0.8 * t, 0.1 * np.sin(3 * t), 1.0 + 0.02 * np.cos(5 * t)], -1)
    maps = rng.normal(scale=0.05, size=(7, 3, 3))
    offsets = rng.normal(scale=0.1, size=(1, 7, 3))
    positions = path[:, None, :] + offsets + np.einsum("tl,mlk->tmk", latent, maps)
    positions[:, 6] += matern_draws(rng, frames, 0.003**2, 25.0, 3)
    return positions + rng.normal(scale=0.0003, size=positions.shape)


def test_smoother_intervals_cover_95_percent_on_data_with_known_noise():
    rng = np.random.default_rng(2)
    inside, total, stds, sq = 0, 0, [], []
    for _ in range(4):
        truth = synthetic_capture(rng)
        for _ in range(6):
            start = int(rng.integers(20, 320))
            holed = truth.copy()
            holed[start : start + 60, 6] = np.nan
            targets = np.isnan(holed[..., 0])
            result = smoother(holed, 100.0, None, RepairOptions(targets=targets))
            error = result.positions_m[start : start + 60, 6] - truth[start : start + 60, 6]
            std = result.std_axes_m[start : start + 60, 6]
            inside += int((np.abs(error) <= 1.96 * std).sum())
            total += error.size
            stds.append(result.std_m[start : start + 60, 6])
            sq.append(error**2)
    coverage = inside / total
    sharpness = np.median(np.concatenate(stds)) / np.sqrt(np.mean(np.concatenate(sq)))
    assert 0.88 <= coverage <= 0.995, coverage
    assert 0.5 <= sharpness <= 2.0, sharpness


def test_uncertain_samples_stay_missing_and_a_missing_marker_stays_missing():
    rng = np.random.default_rng(3)
    truth = synthetic_capture(rng)
    holed = truth.copy()
    holed[100:300, 6] = np.nan  # long: the middle is uncertain at a tight threshold
    holed[:, 5] = np.nan  # never seen
    tight = smoother(holed, 100.0, None, RepairOptions(max_fill_std_m=0.003))
    loose = smoother(holed, 100.0, None, RepairOptions(max_fill_std_m=1.0))
    assert loose.filled[100:300, 6].all()
    assert tight.filled[100:103, 6].all() and not tight.filled[195:205, 6].any()
    causes = tight.still_missing_by_cause
    assert causes["too_uncertain"][195:205, 6].all()
    assert causes["never_seen"][:, 5].all() and not loose.filled[:, 5].any()
    kept = tight.filled[:, 6]
    np.testing.assert_array_equal(tight.positions_m[kept, 6], loose.positions_m[kept, 6])
    assert (tight.std_m[kept, 6] <= 0.003).all()
    # the std grows from the gap's ends towards its middle
    std = loose.std_m[100:300, 6]
    assert std[0] < std[100] and std[-1] < std[100]
