"""The engines group's one open-loop torque generator gives, bit for bit, the sequences its three
callers wrote by hand before (check's gait, accuracy's contact-free motion, conformance's noise):
committed results (results/engines-agree/check/replay.csv) and the tests' tolerances rest on them."""

from __future__ import annotations

import numpy as np
import pytest

from biped_bench.experiments.engines.accuracy import motion_torques
from biped_bench.experiments.engines.check import open_loop_torques as check_torques
from biped_bench.experiments.engines.torques import noise_torques, open_loop_torques


def handwritten_gait(n: int, seed: int = 0, scale: float = 1.0) -> np.ndarray:
    """check.open_loop_torques as it was written before the generator was shared."""
    t = np.arange(n) * 0.02
    rng = np.random.default_rng(seed)
    hip = 0.35 * np.sin(2 * np.pi * 1.2 * t)
    knee = 0.2 * np.sin(2 * np.pi * 2.4 * t)
    a = np.stack([hip, -hip, 0.3 + knee, 0.3 - knee], axis=1)
    return np.clip(a + 0.05 * rng.standard_normal(a.shape), -1, 1) * scale


def handwritten_motion(n: int, seed: int = 0, scale: float = 0.003) -> np.ndarray:
    """accuracy.motion_torques as it was written before."""
    t = np.arange(n) * 0.02
    rng = np.random.default_rng(seed)
    hip = np.sin(2 * np.pi * 1.2 * t)
    knee = np.sin(2 * np.pi * 2.4 * t + 0.5)
    base = np.stack([hip, -hip, knee, -knee], axis=1)
    return scale * (base + 0.3 * rng.standard_normal(base.shape))


@pytest.mark.parametrize("seed", [0, 1, 3, 7])
@pytest.mark.parametrize("n", [1, 50, 150, 500])
def test_each_callers_sequence_is_what_it_wrote_by_hand(n, seed):
    assert np.array_equal(open_loop_torques(n, seed), handwritten_gait(n, seed))
    assert np.array_equal(open_loop_torques(n, seed, 2.5), handwritten_gait(n, seed, 2.5))
    assert check_torques is open_loop_torques  # check's name for it, which tests and benchmarks import
    assert np.array_equal(motion_torques(n, seed), handwritten_motion(n, seed))
    assert np.array_equal(noise_torques(n, seed, 0.002), 0.002 * np.random.default_rng(seed).standard_normal((n, 4)))


def test_the_parameters_mean_what_they_say():
    gait = open_loop_torques(500, 0)
    assert gait.shape == (500, 4) and np.abs(gait).max() <= 1.0  # clipped to +-1
    # Without noise: the hips in antiphase, the knees about their bias, at twice the hip frequency.
    clean = open_loop_torques(100, 0, noise=0.0)
    np.testing.assert_array_equal(clean[:, 0], -clean[:, 1])
    np.testing.assert_allclose(clean[:, 2] + clean[:, 3], 0.6, atol=1e-15)
    assert clean[:, 0].max() == pytest.approx(0.35, abs=0.01) and clean[0, 0] == 0.0
    np.testing.assert_allclose(clean[25, 2] - 0.3, 0.2 * np.sin(2 * np.pi * 2.4 * 0.5), atol=1e-15)
    unclipped = open_loop_torques(100, 0, hip=3.0, clip=None)
    assert np.abs(unclipped).max() > 2.5
    assert noise_torques(10_000, 0, 0.002).std() == pytest.approx(0.002, rel=0.02)
