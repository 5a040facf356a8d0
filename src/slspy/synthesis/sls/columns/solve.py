"""The column decomposition, orchestrated: gather, deduplicate, solve on the executor, assemble."""

from __future__ import annotations

import logging
import os
from collections.abc import Callable
from typing import Any

import numpy as np

from slspy.exceptions import InfeasibleError
from slspy.synthesis.core.achievability import row_footprint
from slspy.synthesis.sls.columns.assemble import assemble
from slspy.synthesis.sls.columns.gather import LOCAL_NAMES, map_gather
from slspy.synthesis.sls.columns.local_conic import check_conic, solve_conic_chunk
from slspy.synthesis.sls.columns.local_kkt import solve_local_chunk
from slspy.synthesis.sls.columns.lookup import Lookup, csr, row_translates
from slspy.synthesis.sls.columns.options import ColumnOptions
from slspy.synthesis.sls.columns.plan import ColumnPlan
from slspy.synthesis.sls.columns.tausets import tau_sets

__all__ = ["solve_columns"]

logger = logging.getLogger(__package__)  # the package's logger, shared by its modules


def _translates(A: Any, B2: Any, plan: ColumnPlan) -> dict[str, Any] | None:
    """The row classes (:func:`~slspy.synthesis.sls.columns.lookup.row_translates`) of the matrices the local
    problems read, or ``None`` when some matrix has wide rows, when no two rows of ``A`` are translates (a
    heterogeneous network: two columns' local problems are translates only if the rows of ``A`` they read are,
    and every column reads at least its own row) or the plan is conic (its l1 weights are per-column data of
    their own)."""
    if plan.conic:
        return None
    classes_a = row_translates(csr(A))
    if classes_a is None or classes_a.size and int(classes_a.max()) + 1 == classes_a.size:
        return None
    classes: list[np.ndarray | None] = []
    seen: list[tuple[Any, np.ndarray | None]] = []
    for M in (B2, *(g for gram in plan.grams for g in gram)):
        c = csr(M)
        # equal matrices (B2 = I and the weights' identity blocks, say) have the same classes: find them once
        same = next((ids for other, ids in seen if other.shape == c.shape and other.nnz == c.nnz
                     and np.array_equal(other.indptr, c.indptr) and np.array_equal(other.indices, c.indices)
                     and np.array_equal(other.data.view(np.int64), c.data.view(np.int64))), False)
        if same is False:
            same = row_translates(c)
            seen.append((c, same))
        classes.append(same)
    if any(c is None for c in classes):
        return None
    grams = [tuple(classes[1 + 3 * k : 4 + 3 * k]) for k in range(len(plan.grams))]
    return {"A": classes_a, "B": classes[0], "grams": grams}


def _distinct_shapes(fcount: np.ndarray, ucount: np.ndarray, rcount: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct footprint shapes ``(|F|, |U|, |R|)`` in lexicographic order and each column's, in linear time."""
    if fcount.size == 0:
        return np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    su, sr = int(ucount.max()) + 1, int(rcount.max()) + 1
    code = (fcount.astype(np.int64) * su + ucount) * sr + rcount  # lexicographic, and small: count them
    present = np.flatnonzero(np.bincount(code))
    index = np.zeros(present[-1] + 1, dtype=np.int64)
    index[present] = np.arange(present.size)
    keys = np.stack([present // (su * sr), present // sr % su, present % sr], axis=1)
    return keys, index[code]


def solve_columns(
    system: Any,
    horizon: int,
    plan: ColumnPlan,
    *,
    executor: Any,
    progress: bool = False,
    chunk_size: int = 64,
    block_columns: int = 8192,
    dense_maps: bool | None = None,
    solver: str | None = None,
    solver_options: dict[str, Any] | None = None,
    equality_tolerance: float = 1e-6,
    options: ColumnOptions | None = None,
) -> tuple[dict[str, Any], float, dict[str, Any]]:
    """Solve the decomposed problem; return ``(maps, objective, info)``.

    A quadratic plan's subproblems are banded KKT systems
    (:func:`~slspy.synthesis.sls.columns.local_kkt.solve_local_chunk`); a conic plan's (:attr:`ColumnPlan.conic`, an
    :class:`~slspy.ElementwiseL1` term) are small cvxpy problems solved with
    ``solver`` (default Clarabel) and ``solver_options``
    (:func:`~slspy.synthesis.sls.columns.local_conic.solve_conic_chunk`); their statuses are checked as on the
    centralized cvxpy path, and ``info["status"]`` is ``"optimal"`` or
    ``"optimal_inaccurate"`` (an equation residual above ``equality_tolerance``
    also counts as inaccurate, with an :class:`~slspy.InaccurateSolutionWarning`).

    ``maps["x"]``/``maps["u"]`` are dense ``(T+1, rows, n)`` arrays when
    ``dense_maps`` (default: ``n <=`` ``options.dense_maps_max_states``), else
    :class:`~slspy.fir.SparseFIRMap`. Columns are processed in
    blocks of ``block_columns`` so that the temporary local data stay small;
    ``chunk_size`` distinct subproblems form one unit of work for the executor.
    ``options`` (a :class:`~slspy.synthesis.sls.columns.options.ColumnOptions`,
    default ``ColumnOptions()``) holds the tunables.
    """
    options = ColumnOptions() if options is None else options

    T = horizon
    n, m = system.n_states, system.n_inputs
    px, pu = plan.patterns(n, m, T)
    Fb = tau_sets(px, (n, n))
    Ub = tau_sets(pu, (m, n))
    A, B2 = csr(system.A), csr(system.B2)
    Fpat = Fb.pattern()
    Upat = Ub.pattern()
    Rpat = row_footprint(A, B2, Fpat, Upat)  # the kernel's per-column rows of the achievability equations
    del Fpat, Upat
    lookA, lookB = Lookup(A), Lookup(B2)
    looks = [(Lookup(g1), Lookup(g2), Lookup(g3)) for g1, g2, g3 in plan.grams]
    fcount, ucount, rcount = np.diff(Fb.indptr), np.diff(Ub.indptr), np.diff(Rpat.indptr)
    shape_keys, shape_inv = _distinct_shapes(fcount, ucount, rcount)

    # 1. distinct local problems (hash of the local data) and distinct right-hand sides
    members = [np.flatnonzero(shape_inv == gi) for gi in range(len(shape_keys))]
    tasks = [(gi, c0) for gi in range(len(shape_keys)) for c0 in range(0, members[gi].size, block_columns)]
    # a column's minimizer does not change when its weights are scaled: normalize them (sum 1 over the
    # terms), so that columns that differ only by s_j share the local problem; the cost is scaled back
    weight = plan.scales.sum(axis=0)
    weight = np.where(weight > 0, weight, 1.0)
    ctx = dict(Fb=Fb, Ub=Ub, Rpat=Rpat, lookA=lookA, lookB=lookB, looks=looks, scales=plan.scales / weight,
               shapes=[tuple(int(v) for v in key) for key in shape_keys], members=members,
               block=block_columns, n=n, m=m, T=T, l1=plan.l1, norm=weight,
               translates=_translates(A, B2, plan) if options.broadcast_columns else None)
    local_names = (*LOCAL_NAMES, "W") if plan.conic else LOCAL_NAMES
    gathered = map_gather(ctx, tasks, executor, min_columns=options.parallel_gather_min_columns)
    del ctx
    # the distinct local problems, numbered in task order (first appearance): problem ``mid`` is row
    # ``mat_row[mid]`` of block ``mat_block[mid]``; a shape gathered in one block has distinct keys already
    blocks_of_shape: dict[tuple, int] = {}
    for block in gathered:
        key = tuple(block["shape"])
        blocks_of_shape[key] = blocks_of_shape.get(key, 0) + 1
    mat_ids: dict[bytes, int] = {}
    mat_block_parts, mat_row_parts = [], []
    by_shape: dict[tuple[int, int, int], list[np.ndarray]] = {}  # each shape's problems, in runs of one block
    n_mats = 0
    block_codes = []
    for b, block in enumerate(gathered):  # in task order: the numbering does not depend on the executor
        f, u, r = block["shape"]
        nkeys = block["key"].shape[0]
        if blocks_of_shape[tuple(block["shape"])] == 1:
            local_ids = n_mats + np.arange(nkeys, dtype=np.int64)
            fresh = np.arange(nkeys)
        else:
            local_ids = np.empty(nkeys, dtype=np.int64)
            fresh_list = []
            for i in range(nkeys):
                kb = bytes(np.array([f, u, r], dtype=np.int64)) + block["key"][i].tobytes()
                mid = mat_ids.get(kb)
                if mid is None:
                    mid = mat_ids[kb] = n_mats + len(fresh_list)
                    fresh_list.append(i)
                local_ids[i] = mid
            fresh = np.asarray(fresh_list, dtype=np.int64)
        mat_block_parts.append(np.full(fresh.size, b, dtype=np.int64))
        mat_row_parts.append(fresh)
        by_shape.setdefault((f, u, r), []).append(n_mats + np.arange(fresh.size, dtype=np.int64))
        n_mats += fresh.size
        # the distinct (problem, position of row j) of the block, in the order of problem * (n + 1) + position
        span = r + 1  # a position among the r equation rows
        local_code = block["inverse"] * span + block["jpos"]
        present = np.flatnonzero(np.bincount(local_code, minlength=nkeys * span))
        codes = local_ids[present // span] * (n + 1) + present % span
        order = np.argsort(codes, kind="stable")
        rank = np.empty(nkeys * span, dtype=np.int64)
        rank[present[order]] = np.arange(order.size)
        block_codes.append((codes[order], rank[local_code], block["J"]))
    mat_block = np.concatenate(mat_block_parts) if mat_block_parts else np.zeros(0, dtype=np.int64)
    mat_row = np.concatenate(mat_row_parts) if mat_row_parts else np.zeros(0, dtype=np.int64)
    # the distinct (problem, position) pairs, numbered in order of first appearance over the blocks
    all_codes = np.concatenate([c for c, _, _ in block_codes]) if block_codes else np.zeros(0, dtype=np.int64)
    distinct, first, inverse = np.unique(all_codes, return_index=True, return_inverse=True)
    by_first = np.argsort(first, kind="stable")
    number = np.empty(distinct.size, dtype=np.int64)
    number[by_first] = np.arange(distinct.size)
    pid_all = number[inverse.ravel()]
    ordered = distinct[by_first]
    pair_arr = np.stack([ordered // (n + 1), ordered % (n + 1)], axis=1).reshape(-1, 2)
    pair_of_col = np.empty(n, dtype=np.int64)
    offset = 0
    for codes, where, J in block_codes:
        pair_of_col[J] = pid_all[offset:offset + codes.size][where]
        offset += codes.size
    del block_codes, all_codes

    # 2. chunks of distinct problems of one shape (each with all its right-hand sides)
    chunks, chunk_pairs = [], []
    # the pairs of each problem (ascending), found without a scan of every pair per chunk
    pairs_by_mid = np.argsort(pair_arr[:, 0], kind="stable")
    mid_start = np.zeros(n_mats + 1, dtype=np.int64)
    np.cumsum(np.bincount(pair_arr[:, 0], minlength=n_mats), out=mid_start[1:])
    local_of_mid = np.zeros(n_mats, dtype=np.int64)
    for (f, u, r), runs in by_shape.items():
        mids = np.concatenate(runs)
        for c0 in range(0, mids.size, chunk_size):
            sel = mids[c0 : c0 + chunk_size]
            local_of_mid[sel] = np.arange(sel.size)
            if sel[-1] - sel[0] + 1 == sel.size:  # consecutive problems (the rule): their pairs are one run
                in_chunk = np.sort(pairs_by_mid[mid_start[sel[0]] : mid_start[sel[-1] + 1]])
            else:
                in_chunk = np.sort(np.concatenate([pairs_by_mid[mid_start[i] : mid_start[i + 1]] for i in sel]))
            pick = _rows_picker(mat_block[sel], mat_row[sel])
            chunks.append({
                "f": f, "u": u, "r": r, "T": T,
                **{name: pick(gathered, name) for name in local_names},
                "rhs_keys": local_of_mid[pair_arr[in_chunk, 0]],
                "rhs_pos": pair_arr[in_chunk, 1],
            })
            if plan.conic:
                chunks[-1].update(solver=solver, options=dict(solver_options or {}))
            chunk_pairs.append(in_chunk)
    del gathered
    logger.info("column decomposition: %d columns, %d shapes, %d distinct local problems, %d chunks",
                n, len(shape_keys), n_mats, len(chunks))
    # the chunks' relative costs for executor="auto" (it times the first chunk and scales by these)
    weights = [_chunk_weight(c) for c in chunks]
    results = executor.map(solve_conic_chunk if plan.conic else solve_local_chunk, chunks, progress=progress,
                           weights=weights)
    status = check_conic(results, solver, equality_tolerance) if plan.conic else "optimal"

    # every distinct solution, zero-padded to the largest footprint, tap-major (the maps read one tap at a
    # time): (T, pairs, f_max) and (T, pairs, u_max)
    fmax = int(shape_keys[:, 0].max()) if n else 0
    umax = int(shape_keys[:, 1].max()) if n else 0
    n_pairs = int(pair_arr.shape[0])
    pair_x = np.zeros((T, n_pairs, fmax))
    pair_u = np.zeros((T, n_pairs, umax))
    pair_cost = np.zeros(n_pairs)
    worst = 0.0
    pair_residual = np.zeros(n_pairs)
    pair_proven = np.zeros(n_pairs, dtype=bool)
    for in_chunk, res in zip(chunk_pairs, results):
        if "infeasible" in res:
            pair_proven[in_chunk] = res["infeasible"]
        pair_x[:, in_chunk, : res["X"].shape[2]] = res["X"].transpose(1, 0, 2)
        pair_u[:, in_chunk, : res["U"].shape[2]] = res["U"].transpose(1, 0, 2)
        pair_cost[in_chunk] = res["cost"]
        if res["eq_residual"].size:
            worst = max(worst, float(res["eq_residual"].max()))
            pair_residual[in_chunk] = res["eq_residual"]
    del results, chunks
    if worst > 1e-9 and not plan.conic:
        failing = np.flatnonzero(pair_proven[pair_of_col])
        if not failing.size:
            failing = np.flatnonzero(pair_residual[pair_of_col] > 1e-9)
        fix = ("relax the locality (larger d), speed up communication or lengthen the horizon" if plan.restricted
               else "lengthen the horizon or add actuators")
        error = InfeasibleError(
            f"the achievability{'/locality' if plan.restricted else ''} equations of column "
            f"{int(failing[0]) if failing.size else '?'} have no solution (residual {worst:.2e}, relative to the "
            f"equation's terms): {fix}."
        )
        error.column = int(failing[0]) if failing.size else None
        raise error
    objective = plan.constant + float(weight @ pair_cost[pair_of_col])

    # 3. the maps, tap by tap, gathered straight from the distinct solutions
    if dense_maps is None:
        dense_maps = n <= options.dense_maps_max_states
    jobs = {"x": (Fb, pair_x, pair_of_col, n, T, dense_maps), "u": (Ub, pair_u, pair_of_col, m, T, dense_maps)}
    if (os.cpu_count() or 1) > 1 and n >= options.parallel_gather_min_columns:
        # writing the maps is mostly fresh memory (page faults) and gathers that release the GIL: build Phi_x
        # and Phi_u side by side, whatever the executor (the same operations: the same maps)
        from concurrent.futures import ThreadPoolExecutor

        with ThreadPoolExecutor(2) as pool:
            futures = {name: pool.submit(assemble, *args) for name, args in jobs.items()}
            maps: dict[str, Any] = {name: future.result() for name, future in futures.items()}
    else:
        maps = {name: assemble(*args) for name, args in jobs.items()}
    del jobs
    info = {
        "decomposition": "columns",
        "n_columns": n,
        "n_shapes": int(len(shape_keys)),
        "n_distinct_subproblems": n_mats,
        "n_distinct_solutions": int(pair_arr.shape[0]),
        "max_footprint": int(fcount.max()) if n else 0,
        "equation_residual": worst,
        "status": status,
    }
    return maps, objective, info


def _rows_picker(blocks: np.ndarray, rows: np.ndarray) -> Callable[[list[dict[str, Any]], str], np.ndarray]:
    """``pick(gathered, name)``: the local data ``name`` of the problems at ``rows`` of ``blocks`` (runs of one
    block), stacked in order; the runs are found once for all the names."""
    cuts = np.flatnonzero(blocks[1:] != blocks[:-1]) + 1
    if not cuts.size and rows.size and rows[-1] - rows[0] + 1 == rows.size:
        # one block, and (rows ascend within a block) consecutive rows: a view
        block, lo, hi = int(blocks[0]), int(rows[0]), int(rows[-1]) + 1
        return lambda gathered, name: gathered[block][name][lo:hi]
    runs = [(int(blocks[s]), rows[s:e]) for s, e in zip(np.r_[0, cuts], np.r_[cuts, blocks.size])]

    def pick(gathered: list[dict[str, Any]], name: str) -> np.ndarray:
        parts = [gathered[block][name][sub] for block, sub in runs]
        return parts[0] if len(parts) == 1 else np.concatenate(parts)

    return pick


#: A chunk's fixed cost, in units of one of its local problems (measured: 1.7 ms for a chunk of 2 problems and
#: 18-21 ms for chunks of 64 on the heterogeneous chain of 3000 states at T = 20: about 1.1 ms + 0.28 ms each).
CHUNK_FIXED_PROBLEMS = 4.0


def _chunk_weight(chunk: dict) -> float:
    """A chunk's relative cost for ``executor="auto"``: its fixed cost plus one unit per distinct local problem."""
    return CHUNK_FIXED_PROBLEMS + float(len(np.unique(chunk["rhs_keys"])))
