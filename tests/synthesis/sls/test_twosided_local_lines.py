"""The batched line factorizations of the localized two-sided path: LAPACK's Cholesky with the pivot check and the
triangular inverses, against the factor's defining identities (``c c' = D`` on the kept rows, ``c c^-1 = I``) and
equations that are dependent by construction."""

from __future__ import annotations

import numpy as np
import pytest

import slspy.synthesis.sls.twosided_local_lines as lines


def _grams(L: int, r: int, seed: int):
    """``L`` Gram matrices ``E E'`` of ``r`` equations; in every third line equation 2 repeats equation 0 plus 1,
    and the last row of every line is padding (zero, flagged ``unit``)."""
    rng = np.random.default_rng(seed)
    E = rng.standard_normal((L, r, r + 3))
    E[::3, 2] = E[::3, 0] + E[::3, 1]
    E[:, -1] = 0.0
    D = np.matmul(E, np.swapaxes(E, 1, 2))
    own = np.einsum("lij,lij->li", E, E)
    unit = np.zeros((L, r), dtype=bool)
    unit[:, -1] = True
    D[:, -1, -1] = 1.0
    return D, unit, own


@pytest.mark.parametrize("r", [5, 12, 40])
def test_cholesky_drops_exactly_the_dependent_equations(r):
    D, unit, own = _grams(30, r, seed=r)
    c, dropped = lines._cholesky(D, unit, own, 1e-10)
    expected = np.zeros_like(dropped)
    expected[::3, 2] = True
    assert np.array_equal(dropped, expected)
    keep = ~dropped & ~unit
    for k in range(D.shape[0]):  # on the kept rows, the factor reproduces the Gram matrix
        rows = np.flatnonzero(keep[k])
        np.testing.assert_allclose((c[k] @ c[k].T)[np.ix_(rows, rows)], D[k][np.ix_(rows, rows)], atol=1e-10 * r)
        assert np.all(c[k][~keep[k]][:, ~keep[k]] == np.eye(int(np.count_nonzero(~keep[k]))))
    reference, ref_dropped = lines._pivoted_cholesky(D, unit, own, 1e-10)
    assert np.array_equal(ref_dropped, dropped)
    np.testing.assert_allclose(c, reference, atol=1e-9)


def test_cholesky_of_independent_lines_is_lapacks():
    rng = np.random.default_rng(3)
    E = rng.standard_normal((16, 9, 12))
    D = np.matmul(E, np.swapaxes(E, 1, 2))
    c, dropped = lines._cholesky(D, np.zeros((16, 9), dtype=bool), np.einsum("lij,lij->li", E, E), 1e-10)
    assert not dropped.any()
    np.testing.assert_array_equal(c, np.linalg.cholesky(D))


@pytest.mark.parametrize("r", [6, lines.LAPACK_INVERSE_WIDTH, 45])
def test_lower_inverse_on_both_sides_of_the_lapack_width(r):
    rng = np.random.default_rng(r)
    c = np.tril(rng.standard_normal((7, r, r))) + 4.0 * np.eye(r)
    inverse = lines._lower_inverse(c)
    np.testing.assert_allclose(np.matmul(c, inverse), np.broadcast_to(np.eye(r), c.shape), atol=1e-12)
    assert np.all(np.triu(inverse, 1) == 0.0)
