"""The column path's vectorized pieces against straightforward references written here.

The maps' assembly (:func:`~slspy.synthesis.sls.columns.assemble.assemble`) against a loop over columns,
entries and taus; the batched local KKT solve against each problem solved alone; the chain's objective
linear in ``n`` (the paper chain's localized H2: interior columns identical).
"""

import numpy as np
import pytest
import scipy.sparse as sp

import slspy
import slspy.synthesis.sls.columns.solve as column_solve
from slspy.fir import SparseFIRMap
from slspy.sls import H2, SLS, Locality
from slspy.synthesis.core.locality import locality_patterns
from slspy.synthesis.sls.columns import ColumnOptions, solve_local_chunk
from slspy.synthesis.sls.columns.assemble import assemble
from slspy.synthesis.sls.columns.tausets import WORD_BITS, tau_sets

LOCALITY = dict(d=3, comm_speed=2, act_delay=1)
SYSTEMS = {
    "chain": lambda n: slspy.systems.chain(n, sparse=True),
    "heterogeneous": lambda n: slspy.systems.random_chain(n, rng=3, spectral_radius=0.9, sparse=True),
}


def _reference_map(bits, values, pair_of_col, nrows, T):
    """``tap[tau][i, j] = values[pair_of_col[j], tau - 1, k]`` (``k``: row ``i``'s place in column ``j``), by loops."""
    struct = bits.struct
    out = np.zeros((T + 1, nrows, struct.shape[1]))
    for j in range(struct.shape[1]):
        for k in range(struct.indptr[j], struct.indptr[j + 1]):
            i = struct.indices[k]
            word = bits.words[struct.data[k] - 1]
            for t in range(T):
                if (int(word[t // WORD_BITS]) >> (t % WORD_BITS)) & 1:
                    out[t + 1, i, j] = values[pair_of_col[j], t, k - struct.indptr[j]]
    return out


@pytest.mark.parametrize("kind", sorted(SYSTEMS))
@pytest.mark.parametrize("T", [12, 70])  # 70 taus: two words of bits per entry
def test_assembly_equals_the_loop_reference(kind, T):
    system = SYSTEMS[kind](40)
    n = system.n_states
    px, pu = locality_patterns(system.A, system.B2, horizon=T, **LOCALITY)
    rng = np.random.default_rng(7)
    for patterns, nrows in ((px, n), (pu, system.n_inputs)):
        bits = tau_sets(patterns, (nrows, n))
        kmax = int(np.diff(bits.indptr).max())
        n_pairs = 9
        values = rng.standard_normal((n_pairs, T, kmax))
        pair_of_col = rng.integers(0, n_pairs, size=n)
        ref = _reference_map(bits, values, pair_of_col, nrows, T)
        taps_first = np.ascontiguousarray(values.transpose(1, 0, 2))  # assemble reads (T, pairs, k)
        sparse_map = assemble(bits, taps_first, pair_of_col, nrows, T, False)
        assert isinstance(sparse_map, SparseFIRMap)
        assert np.array_equal(sparse_map.toarray(), ref)
        assert np.array_equal(assemble(bits, taps_first, pair_of_col, nrows, T, True), ref)
        for tau, tap in enumerate(sparse_map.taps[1:], start=1):
            # the stored pattern is the locality support at tau, in canonical CSR form
            want = sp.csr_array(patterns[tau - 1], dtype=bool)
            want.eliminate_zeros()
            want.sort_indices()
            assert np.array_equal(tap.indptr, want.indptr) and np.array_equal(tap.indices, want.indices)
            assert tap.has_canonical_format and not tap.indices.flags.writeable


@pytest.mark.parametrize("kind", sorted(SYSTEMS))
def test_solved_maps_equal_the_loop_assembly_of_the_column_solutions(kind, monkeypatch):
    """The maps of a solve equal the loop reference built from the same distinct solutions."""
    captured = []
    real = column_solve.assemble

    def spy(*args):
        captured.append(args)
        return real(*args)

    monkeypatch.setattr(column_solve, "assemble", spy)
    system = SYSTEMS[kind](60)
    sparse_maps = ColumnOptions(dense_maps_max_states=0)
    result = (SLS(horizon=10, column_options=sparse_maps) + H2() + Locality(**LOCALITY)).solve(system)
    assert [args[3] for args in captured] == [system.n_states, system.n_inputs]
    for name, (bits, values, pair_of_col, nrows, T, _) in zip(("x", "u"), captured):
        ref = _reference_map(bits, values.transpose(1, 0, 2), pair_of_col, nrows, T)  # (T, pairs, k) handed in
        assert np.array_equal(result.maps[name].toarray(), ref)


def _one_problem(chunk, k):
    """The chunk's problem ``k`` alone, with its right-hand sides."""
    mine = chunk["rhs_keys"] == k
    part = {**chunk, **{name: chunk[name][k : k + 1] for name in ("A", "B", "P", "fbits", "ubits", "Q")}}
    part.update(rhs_keys=np.zeros(int(mine.sum()), dtype=np.int64), rhs_pos=chunk["rhs_pos"][mine])
    return part, mine


@pytest.mark.parametrize("kind", sorted(SYSTEMS))
def test_batched_local_solves_equal_each_problem_solved_alone(kind, monkeypatch):
    chunks = []
    real = column_solve.solve_local_chunk

    def spy(chunk):
        chunks.append(chunk)
        return real(chunk)

    monkeypatch.setattr(column_solve, "solve_local_chunk", spy)
    # small input entries make some local problems badly scaled: the balanced branch runs too
    system = SYSTEMS[kind](90)
    B2 = sp.diags_array(np.where(np.arange(90) % 7 == 0, 1e-7, 1.0)).tocsr()
    system = slspy.systems.LTISystem(A=system.A, B1=system.B1, B2=B2, C1=system.C1, D12=system.D12)
    (SLS(horizon=10) + H2() + Locality(**LOCALITY)).solve(system)
    if kind == "heterogeneous":
        assert max(c["A"].shape[0] for c in chunks) > 16  # several batches in one chunk
    for chunk in chunks:
        batched = solve_local_chunk(chunk)
        for k in range(chunk["A"].shape[0]):
            part, mine = _one_problem(chunk, k)
            alone = solve_local_chunk(part)
            for name in ("X", "U", "cost", "eq_residual", "infeasible"):
                assert np.array_equal(batched[name][mine], alone[name]), (name, k)


def test_the_paper_chains_localized_objective_is_linear_in_n():
    """Interior columns of the paper chain have one local problem: J(n) = a + b n exactly in structure."""
    alg = SLS(horizon=20) + H2() + Locality(**LOCALITY)
    sizes = (200, 400, 800)
    costs = [alg.solve(slspy.systems.chain(n, sparse=True)).objective_value for n in sizes]
    slope = (costs[1] - costs[0]) / (sizes[1] - sizes[0])
    assert costs[2] == pytest.approx(costs[0] + slope * (sizes[2] - sizes[0]), rel=1e-12)
