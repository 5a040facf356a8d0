"""The column solver's tunables, as one frozen options object passed down the calls."""

from __future__ import annotations

from dataclasses import dataclass

from slspy._validation import as_count, as_flag

__all__ = ["ColumnOptions", "DENSE_MAPS_MAX_STATES", "PARALLEL_GATHER_MIN_COLUMNS"]

#: Results keep dense ``(T+1, n, n)`` maps up to this many states; above it,
#: ``result.maps`` holds :class:`~slspy.fir.SparseFIRMap` objects.
DENSE_MAPS_MAX_STATES = 300


#: Gather in forked worker processes (``executor="processes"``) from this many columns on.
PARALLEL_GATHER_MIN_COLUMNS = 20_000


@dataclass(frozen=True)
class ColumnOptions:
    """Tunables of :func:`~slspy.synthesis.sls.columns.solve.solve_columns` (defaults: the module constants).

    Parameters
    ----------
    dense_maps_max_states : int, default :data:`DENSE_MAPS_MAX_STATES`
        Results keep dense ``(T+1, rows, n)`` maps up to this many states (when the call does not say
        ``dense_maps``); above it, :class:`~slspy.fir.SparseFIRMap` objects.
    parallel_gather_min_columns : int, default :data:`PARALLEL_GATHER_MIN_COLUMNS`
        From this many columns on, the two maps are assembled side by side on two threads (on a machine with
        two cores or more, whatever the executor) and, with ``executor="processes"``, the local problems are
        gathered by forked workers (the results are bit-identical either way).
    broadcast_columns : bool, default True
        Find the columns whose local problems are identical by construction (translated footprints on
        rows of the same values: the interior of a homogeneous network) from integer keys, gather the
        local data of one column per class and give it to the others, instead of gathering every column
        (the results are bit-identical either way; ``False`` gathers every column).

    Examples
    --------
    >>> from slspy.synthesis.sls.columns import ColumnOptions
    >>> ColumnOptions(parallel_gather_min_columns=0).dense_maps_max_states
    300
    """

    dense_maps_max_states: int = DENSE_MAPS_MAX_STATES
    parallel_gather_min_columns: int = PARALLEL_GATHER_MIN_COLUMNS
    broadcast_columns: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "broadcast_columns", as_flag(self.broadcast_columns, "broadcast_columns"))
        object.__setattr__(self, "dense_maps_max_states",
                           as_count(self.dense_maps_max_states, "dense_maps_max_states", minimum=0))
        object.__setattr__(self, "parallel_gather_min_columns",
                           as_count(self.parallel_gather_min_columns, "parallel_gather_min_columns", minimum=0))
