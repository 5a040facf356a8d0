"""The local data of every column, reduced to its distinct local problems."""

from __future__ import annotations

from typing import Any

import numpy as np

from slspy.exceptions import SolverError
from slspy.synthesis.sls.columns.lookup import column_entries, positions, unique_rows
from slspy.synthesis.sls.columns.options import PARALLEL_GATHER_MIN_COLUMNS
from slspy.synthesis.sls.columns.tausets import free_at

__all__ = ["LOCAL_NAMES", "gather_block", "map_gather"]

#: The per-problem arrays of a local problem (plus ``"W"``, the l1 weights, on conic plans).
LOCAL_NAMES = ("A", "B", "P", "fbits", "ubits", "Q")


def gather_block(ctx: dict[str, Any], task: tuple[int, int]) -> dict[str, Any]:
    """Local data of one block of columns of one shape, reduced to its distinct problems.

    ``ctx`` holds the solve's inputs (see :func:`~slspy.synthesis.sls.columns.solve.solve_columns`);
    ``task`` is ``(shape group, first column of the block)``. With ``ctx["translates"]`` (the row classes of
    :func:`~slspy.synthesis.sls.columns.lookup.row_translates`), columns whose local data are identical by
    construction (translated footprints on rows of the same classes, equal bit sets and weights) are found
    from integer keys first, and only one column of each such class is gathered; the others receive its
    data (the result is the same bit for bit: every distinct local problem has one of them).
    """
    gi, c0 = task
    f, u, r = ctx["shapes"][gi]
    J = ctx["members"][gi][c0 : c0 + ctx["block"]]
    Fidx, fbits = ctx["Fb"].columns(J, f)
    Uidx, ubits = ctx["Ub"].columns(J, u)
    Ridx, _ = column_entries(ctx["Rpat"], J, r)
    translates = ctx.get("translates")
    if translates is None or J.size < 2:
        return _gather(ctx, J, (f, u, r), Fidx, fbits, Uidx, ubits, Ridx)
    jj = J[:, None].astype(np.int64)
    parts = [Fidx - jj, Uidx - jj, Ridx - jj, fbits.reshape(J.size, -1), ubits.reshape(J.size, -1),
             translates["A"][Ridx], translates["B"][Ridx]]
    for gxx, gxu, guu in translates["grams"]:
        parts += [gxx[Fidx], gxu[Fidx], guu[Uidx]]
    parts += [np.ascontiguousarray(scale[J]).view(np.int64)[:, None] for scale in ctx["scales"]]
    reps, cls = unique_rows(np.concatenate(parts, axis=1))
    del parts
    if 2 * reps.size > J.size:  # little to share: gather every column
        return _gather(ctx, J, (f, u, r), Fidx, fbits, Uidx, ubits, Ridx)
    out = _gather(ctx, J[reps], (f, u, r), Fidx[reps], fbits[reps], Uidx[reps], ubits[reps], Ridx[reps])
    out["J"] = J
    out["inverse"] = out["inverse"][cls]
    out["jpos"] = out["jpos"][cls]
    return out


def _gather(ctx: dict[str, Any], J: np.ndarray, shape: tuple[int, int, int], Fidx: np.ndarray, fbits: np.ndarray,
            Uidx: np.ndarray, ubits: np.ndarray, Ridx: np.ndarray) -> dict[str, Any]:
    """The local data of columns ``J`` (footprints ``Fidx``, ``Uidx``, rows ``Ridx``), deduplicated."""
    f, u, _ = shape
    n = ctx["n"]
    Aloc = ctx["lookA"](Ridx[:, :, None], Fidx[:, None, :])
    Bloc = ctx["lookB"](Ridx[:, :, None], Uidx[:, None, :])
    P = positions(Ridx, Fidx, n)
    jpos = positions(Ridx, J[:, None].astype(np.int64), n)[:, 0]
    Q = np.zeros((J.size, f + u, f + u))
    for term, (gxx, gxu, guu) in enumerate(ctx["looks"]):
        s = ctx["scales"][term][J][:, None, None]
        Q[:, :f, :f] += s * gxx(Fidx[:, :, None], Fidx[:, None, :])
        xu = s * gxu(Fidx[:, :, None], Uidx[:, None, :])
        Q[:, :f, f:] += xu
        Q[:, f:, :f] += np.transpose(xu, (0, 2, 1))
        Q[:, f:, f:] += s * guu(Uidx[:, :, None], Uidx[:, None, :])
    parts = [Aloc.reshape(J.size, -1), Bloc.reshape(J.size, -1), P.astype(np.float64),
             fbits.reshape(J.size, -1).view(np.float64), ubits.reshape(J.size, -1).view(np.float64),
             Q.reshape(J.size, -1)]
    names, values = list(LOCAL_NAMES), [Aloc, Bloc, P, fbits, ubits, Q]
    if ctx["l1"]:
        W = _l1_weights(ctx, J, Fidx, Uidx, fbits, ubits)
        parts.append(W.reshape(J.size, -1))
        names.append("W")
        values.append(W)
    key = np.concatenate(parts, axis=1)
    first, inverse = unique_rows(key)
    local = dict(zip(names, values))
    if first.size == J.size:  # every column its own problem (a heterogeneous network): no copies
        return {"J": J, "shape": shape, "key": key, "inverse": inverse, "jpos": jpos, **local}
    return {"J": J, "shape": shape, "key": key[first], "inverse": inverse, "jpos": jpos,
            **{name: value[first] for name, value in local.items()}}


def _l1_weights(ctx: dict[str, Any], J: np.ndarray, Fidx: np.ndarray, Uidx: np.ndarray, fbits: np.ndarray,
                ubits: np.ndarray) -> np.ndarray:
    """``(len(J), T, f+u)``: the l1 weight of each local entry (zero where it is not free), normalized."""
    T = ctx["T"]
    f, u = Fidx.shape[1], Uidx.shape[1]
    W = np.zeros((J.size, T, f + u))
    for alpha, name, weight in ctx["l1"]:
        rows, sl = (Fidx, slice(0, f)) if name == "x" else (Uidx, slice(f, f + u))
        if weight.ndim == 0:
            W[:, :, sl] += alpha * float(weight)
            continue
        full = np.broadcast_to(weight, (T + 1, ctx["n" if name == "x" else "m"], ctx["n"]))[1:]
        # full[t, rows[c, k], J[c]] -> (T, len(J), k): a gather from the (possibly broadcast) weight
        W[:, :, sl] += alpha * np.transpose(full[:, rows, J[:, None]], (1, 0, 2))
    free = np.concatenate([free_at(fbits, T), free_at(ubits, T)], axis=2)
    # a column's minimizer is unchanged when its whole objective is scaled: the same factor as its H2 terms
    return W * free / ctx["norm"][J][:, None, None]


def _gather_worker(ctx: dict[str, Any], tasks: list[tuple[int, int]], conn: Any) -> None:
    """A forked worker: gather ``tasks`` and send the results (or the error) back."""
    try:
        conn.send(("ok", [gather_block(ctx, task) for task in tasks]))
    except BaseException as exc:  # noqa: BLE001 (reported to the parent, which raises a typed error)
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
    finally:
        conn.close()


def map_gather(ctx: dict[str, Any], tasks: list[tuple[int, int]], executor: Any, *,
               min_columns: int = PARALLEL_GATHER_MIN_COLUMNS) -> list[dict[str, Any]]:
    """:func:`gather_block` over ``tasks``, in order.

    With a :class:`~slspy.synthesis.core.executors.ProcessExecutor` and a
    large network (``min_columns`` columns or more,
    :attr:`~slspy.synthesis.sls.columns.options.ColumnOptions.parallel_gather_min_columns`), the
    blocks are split among forked worker processes, which inherit ``ctx``
    instead of receiving it pickled; they run the same numpy code (no BLAS),
    so the result is the same bit for bit.
    """
    import multiprocessing as mp

    from slspy.synthesis.core.executors import ProcessExecutor

    workers = getattr(executor, "workers", 1)
    parallel = (
        isinstance(executor, ProcessExecutor) and workers > 1 and len(tasks) > 1
        and ctx["n"] >= min_columns and "fork" in mp.get_all_start_methods()
    )
    if not parallel:
        return [gather_block(ctx, task) for task in tasks]
    fork = mp.get_context("fork")
    bounds = np.linspace(0, len(tasks), min(workers, len(tasks)) + 1).round().astype(int)
    running = []
    for a, b in zip(bounds[:-1], bounds[1:]):
        recv, send = fork.Pipe(duplex=False)
        proc = fork.Process(target=_gather_worker, args=(ctx, tasks[a:b], send), daemon=True)
        proc.start()
        send.close()
        running.append((proc, recv))
    out: list[dict[str, Any]] = []
    failure = None
    for proc, recv in running:
        try:
            status, payload = recv.recv()
        except EOFError:
            status, payload = "error", f"the worker died (exit code {proc.exitcode})"
        proc.join()
        if status == "ok":
            out.extend(payload)
        elif failure is None:
            failure = payload
    if failure is not None:
        raise SolverError(f"a worker process failed while gathering the column problems ({failure}); "
                          "use executor='serial'.")
    return out
