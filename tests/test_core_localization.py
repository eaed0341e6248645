"""Particle filter bank: convergence, covariance, timing edge cases, safe resampling."""

import math

import numpy as np
import pytest

from cp_fusion_server.core import ParticleFilterBank, PFParams, systematic_resample_rows
from cp_fusion_server.presets import paper_fusion

PAPER_PF = PFParams(**paper_fusion()["particles"])  # the paper preset's filters


def _drive(bank, sid, steps, std, rng, dt=0.1, v=10.0, w=0.2, t0=0):
    """A car on a circle (speed v, yaw rate w); reports with noise std. Returns (truth, ests)."""
    x, y, th = 0.0, 0.0, 0.0
    truth, ests = [], []
    for i in range(steps):
        if i:
            x += v * dt * math.cos(th + w * dt / 2)
            y += v * dt * math.sin(th + w * dt / 2)
            th += w * dt
        e = bank.update(
            sid,
            t0 + int(i * dt * 1e9),
            x + rng.normal(0, std),
            y + rng.normal(0, std),
            th + rng.normal(0, 0.01),
            v,
            w,
            (std, 0.01),
        )
        truth.append((x, y, th))
        ests.append(e)
    return np.array(truth), ests


def test_filter_converges_within_measurement_noise_on_a_turning_car():
    rng = np.random.default_rng(0)
    bank = ParticleFilterBank(PAPER_PF, rng=1)
    truth, ests = _drive(bank, 7, 80, 0.3, rng)
    err = np.array([math.hypot(e.x - t[0], e.y - t[1]) for e, t in zip(ests[20:], truth[20:])])
    assert err.mean() < 0.3  # better than a single report (mean error of a 2-D 0.3 m Gaussian ≈ 0.38)
    yaw_err = np.abs([(e.yaw - t[2] + math.pi) % (2 * math.pi) - math.pi for e, t in zip(ests[20:], truth[20:])])
    assert yaw_err.mean() < 0.02
    assert ests[-1].pos_sigma < 0.3


def test_covariance_grows_when_reports_get_noisy():
    rng = np.random.default_rng(2)
    calm = ParticleFilterBank(PAPER_PF, rng=3)
    noisy = ParticleFilterBank(PAPER_PF, rng=3)
    _, e_calm = _drive(calm, 1, 40, 0.1, rng)
    _, e_noisy = _drive(noisy, 1, 40, 1.5, rng)
    assert e_noisy[-1].pos_sigma > 3 * e_calm[-1].pos_sigma
    assert e_noisy[-1].cov.shape == (3, 3)
    assert np.allclose(e_noisy[-1].cov, e_noisy[-1].cov.T)


def test_first_message_out_of_order_and_gap():
    bank = ParticleFilterBank(PAPER_PF.model_copy(update={"max_gap_s": 1.0}), rng=0)
    e = bank.update(3, 1_000_000_000, 10.0, 20.0, math.pi - 0.01, 0.0, 0.0, (0.2, 0.02))
    assert e.reinitialised and abs(e.x - 10.0) < 0.1 and abs(e.y - 20.0) < 0.1
    # yaw near ±π: the circular mean must not average to 0
    assert abs((e.yaw - (math.pi - 0.01) + math.pi) % (2 * math.pi) - math.pi) < 0.02
    e2 = bank.update(3, 1_100_000_000, 10.5, 20.0, math.pi - 0.01, 5.0, 0.0, (0.2, 0.02))
    assert not e2.reinitialised
    late = bank.update(3, 1_050_000_000, 99.0, 99.0, 0.0, 0.0, 0.0, (0.2, 0.02))
    assert late.ignored and late.x == pytest.approx(e2.x) and bank.stats["ignored_out_of_order"] == 1
    same = bank.update(3, 1_100_000_000, 10.5, 20.0, math.pi - 0.01, 5.0, 0.0, (0.2, 0.02))
    assert not same.ignored and not same.reinitialised  # dt == 0: re-weight only
    back = bank.update(3, 9_000_000_000, 50.0, -5.0, 0.5, 0.0, 0.0, (0.2, 0.02))  # vanished for 8 s
    assert back.reinitialised and abs(back.x - 50.0) < 0.1
    bank.forget(3)
    assert 3 not in bank
    again = bank.update(3, 9_100_000_000, 50.0, -5.0, 0.5, 0.0, 0.0, (0.2, 0.02))
    assert again.reinitialised


def test_teleport_is_treated_as_lost_and_reinitialised():
    bank = ParticleFilterBank(PAPER_PF, rng=0)
    bank.update(1, 0, 0.0, 0.0, 0.0, 0.0, 0.0, (0.1, 0.01))
    e = bank.update(1, 100_000_000, 200.0, 0.0, 0.0, 0.0, 0.0, (0.1, 0.01))
    assert e.reinitialised and abs(e.x - 200.0) < 0.1


def test_speed_zero_with_yaw_rate_does_not_divide_by_zero():
    bank = ParticleFilterBank(PAPER_PF, rng=0)
    bank.update(1, 0, 0.0, 0.0, 0.0, 0.0, 0.5, (0.1, 0.01))
    e = bank.update(1, 100_000_000, 0.0, 0.0, 0.0, 0.0, 0.5, (0.1, 0.01))
    assert np.isfinite(e.pose).all()


def test_many_agents_in_one_call_match_their_reports():
    bank = ParticleFilterBank(PAPER_PF.model_copy(update={"count": 64}), rng=0)
    ids = list(range(40))
    meas = np.column_stack([np.arange(40) * 10.0, np.zeros(40), np.zeros(40)])
    for step in range(5):
        out = bank.update_many(
            ids, [step * 100_000_000] * 40, meas + [step * 1.0, 0, 0], [10.0] * 40, [0.0] * 40, [0.2] * 40, [0.02] * 40
        )
    xs = np.array([e.x for e in out])
    assert np.all(np.abs(xs - (meas[:, 0] + 4.0)) < 0.3)


def test_systematic_resampling_is_safe_when_weights_sum_below_one():
    rng = np.random.default_rng(0)
    w = np.full((3, 1000), 1.0 / 1000) * (1 - 1e-12)  # cumulative sum ends just below 1
    w[1, -1] = 0.5
    idx = systematic_resample_rows(w, rng)
    assert idx.shape == (3, 1000) and idx.min() >= 0 and idx.max() <= 999
    # a dominant particle receives about its share
    assert abs(np.count_nonzero(idx[1] == 999) / 1000 - 0.5 / w[1].sum()) < 0.01


def _sharp_heading_errors(proposal: str, runs: int = 100, steps: int = 60) -> tuple[float, float]:
    """Position rms error of ``runs`` cars reporting a 2 m position and a 0.001 rad heading at
    10 Hz (steps 20..), and the rms of the plain running mean of the reports (the ideal)."""
    rng = np.random.default_rng(0)
    params = PFParams(count=1024, process_std_xy=0.2, motion_model="centre", yaw_proposal=proposal)
    bank = ParticleFilterBank(params, rng=1)
    ids = list(range(runs))
    err, ideal, acc = [], [], np.zeros((runs, 2))
    for t in range(steps):
        truth = np.stack([np.full(runs, 1.0 * t), np.zeros(runs), np.zeros(runs)], axis=1)
        meas = truth.copy()
        meas[:, :2] += 2.0 * rng.standard_normal((runs, 2))
        est = bank.update_many(ids, [t * 10**8] * runs, meas, [10.0] * runs, [0.0] * runs, [2.0] * runs, [0.001] * runs)
        acc += meas[:, :2] - truth[:, :2]
        if t >= 20:
            err.append(np.hypot(*(np.array([[e.x, e.y] for e in est]) - truth[:, :2]).T))
            ideal.append(np.hypot(*(acc / (t + 1)).T))
    return float(np.sqrt(np.mean(np.square(err)))), float(np.sqrt(np.mean(np.square(ideal))))


def test_optimal_heading_proposal_keeps_averaging_positions_when_the_heading_is_sharp():
    """A heading reported far sharper than the heading process noise (0.001 rad against
    0.016 rad per step) leaves the bootstrap filter few particles with weight each step, so its
    position no longer averages the reports; drawing headings given the report does."""
    optimal, ideal = _sharp_heading_errors("optimal")
    prior, _ = _sharp_heading_errors("prior")
    assert optimal < 1.15 * ideal, (optimal, ideal)
    assert prior > 1.1 * optimal, (prior, optimal)
