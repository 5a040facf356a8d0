"""Noise models: exact blocks, determinism, statistics against the requested distribution."""

from __future__ import annotations

import numpy as np
import pytest

from slspy.noise import (
    ConcatenatedNoise,
    FixedNoise,
    GaussianNoise,
    ImpulseNoise,
    SumNoise,
    UniformNoise,
    ZeroNoise,
    concatenate,
)


def test_impulse_block():
    ref = np.zeros((30, 10))
    ref[0, 5] = 10.0
    np.testing.assert_array_equal(ImpulseNoise(n_w=10, index=5, magnitude=10).generate(30), ref)
    late = ImpulseNoise(n_w=3, index=2, magnitude=-2.0, time=4).generate(6)
    ref = np.zeros((6, 3))
    ref[4, 2] = -2.0
    np.testing.assert_array_equal(late, ref)
    assert not ImpulseNoise(n_w=3, index=2, time=9).generate(5).any()


def test_zero_and_fixed():
    assert ZeroNoise(4).generate(7).shape == (7, 4) and not ZeroNoise(4).generate(7).any()
    w = np.arange(12.0).reshape(6, 2)
    np.testing.assert_array_equal(FixedNoise(w).generate(4), w[:4])
    np.testing.assert_array_equal(FixedNoise(np.arange(5.0)).generate(5), np.arange(5.0).reshape(5, 1))
    w[0, 0] = 100.0  # the model holds its own copy
    assert FixedNoise(np.zeros((2, 2))).generate(2)[0, 0] == 0.0


@pytest.mark.parametrize(
    "make",
    [lambda s: GaussianNoise(3, rng=s), lambda s: UniformNoise(3, bound=2.0, rng=s),
     lambda s: GaussianNoise(covariance=np.diag([1.0, 2.0, 3.0]), rng=np.random.default_rng(s))],
)
def test_same_seed_same_realization(make):
    a, b = make(11), make(11)
    np.testing.assert_array_equal(a.generate(20), a.generate(20))
    np.testing.assert_array_equal(a.generate(20), b.generate(20))
    assert not np.array_equal(make(11).generate(20), make(12).generate(20))


def test_generator_argument_is_not_advanced():
    gen = np.random.default_rng(5)
    state = gen.bit_generator.state
    GaussianNoise(2, rng=gen).generate(10)
    assert gen.bit_generator.state == state


def test_gaussian_statistics():
    cov = np.array([[2.0, 0.6, 0.0], [0.6, 1.0, -0.3], [0.0, -0.3, 0.5]])
    mean = np.array([1.0, -2.0, 0.5])
    w = GaussianNoise(mean=mean, covariance=cov, rng=0).generate(200_000)
    # standard errors are about sqrt(2/200000) * scale: 4 sigma bands
    np.testing.assert_allclose(w.mean(axis=0), mean, atol=0.02)
    np.testing.assert_allclose(np.cov(w.T), cov, atol=0.03)
    assert GaussianNoise(mean=mean, covariance=cov).covariance == pytest.approx(cov)


def test_gaussian_std_and_singular_covariance():
    w = GaussianNoise(2, std=[0.0, 3.0], rng=1).generate(50_000)
    assert np.all(w[:, 0] == 0.0)
    assert np.std(w[:, 1]) == pytest.approx(3.0, rel=0.02)
    # rank-1 covariance: w lies on the line spanned by (1, 1)
    w = GaussianNoise(covariance=[[1.0, 1.0], [1.0, 1.0]], rng=2).generate(100)
    np.testing.assert_allclose(w[:, 0], w[:, 1], atol=1e-12)


def test_uniform_bounds():
    low, high = np.array([-1.0, 0.0, 5.0]), np.array([1.0, 0.5, 5.0])
    w = UniformNoise(3, low=low, high=high, rng=3).generate(10_000)
    assert np.all(w >= low) and np.all(w <= high)
    assert np.all(w[:, 2] == 5.0)
    np.testing.assert_allclose(w.mean(axis=0), (low + high) / 2, atol=0.02)


def test_sum_and_concatenate_are_the_numpy_sum_and_stack():
    a, b = GaussianNoise(2, rng=1), UniformNoise(2, rng=2)
    np.testing.assert_array_equal((a + b).generate(9), a.generate(9) + b.generate(9))
    np.testing.assert_allclose(SumNoise(a, b, a).generate(9), 2 * a.generate(9) + b.generate(9), rtol=1e-15)
    c = ImpulseNoise(n_w=1, index=0)
    stacked = concatenate(a, c)
    assert isinstance(stacked, ConcatenatedNoise) and stacked.n_w == 3
    np.testing.assert_array_equal(stacked.generate(4), np.hstack([a.generate(4), c.generate(4)]))
    assert a.__add__(3) is NotImplemented


def test_generated_blocks_are_read_only():
    w = GaussianNoise(2, rng=0).generate(3)
    with pytest.raises(ValueError, match="read-only"):
        w[0, 0] = 1.0
    assert GaussianNoise(2, rng=0).generate(0).shape == (0, 2)
