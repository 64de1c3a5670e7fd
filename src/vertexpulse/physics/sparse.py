"""Assembly of sparse matrices straight into CSC order, with the pattern built once.

A Jacobian is a sum of many small contributions whose (row, column) positions depend only on the
topology. :class:`CSCAssembler` takes those positions once, builds the CSC pattern (what CVODE's
sparse solver wants, ``JJ`` in CSC order) and a map from every contribution to its slot; each
evaluation then only sums values into slots with one ``numpy.add.at`` (unbuffered, in the order
of the contributions, so the sums are those of ``numpy.bincount``; it writes straight into the
caller's array and needs no pass to find the largest slot).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from vertexpulse.space.polygon import ArrayPool

__all__ = ["CSCAssembler", "dense_positions"]


def dense_positions(pattern) -> np.ndarray:
    """Flat row-major positions in the dense ``(n, m)`` matrix of each stored entry of the CSC
    ``pattern`` (a ``scipy.sparse.csc_matrix`` or anything with ``shape``, ``indptr`` and
    ``indices``), in CSC order, shape (nnz,) int64: ``dense.ravel()[positions] = data`` fills
    the dense matrix from its CSC data."""
    n_cols = pattern.shape[1]
    cols = np.repeat(np.arange(n_cols, dtype=np.int64), np.diff(pattern.indptr))
    return np.asarray(pattern.indices, dtype=np.int64) * n_cols + cols


class CSCAssembler:
    """Sum contributions at fixed positions into the data array of a CSC matrix.

    Parameters
    ----------
    rows, cols : ndarray of int, shape (M,)
        Position of every contribution; entries with a negative row or column are dropped
        (contributions to prescribed degrees of freedom).
    shape : (int, int)

    Attributes
    ----------
    pattern : scipy.sparse.csc_matrix
        The sparsity pattern (ones), sorted indices, no duplicates.
    nnz : int
    """

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]):
        rows = np.asarray(rows, dtype=np.int64)
        cols = np.asarray(cols, dtype=np.int64)
        keep = (rows >= 0) & (cols >= 0)
        n_rows, n_cols = shape
        key = cols[keep] * n_rows + rows[keep]          # column-major order = CSC order
        uniq, inverse = np.unique(key, return_inverse=True)
        self.shape = shape
        self.nnz = len(uniq)
        slot = np.full(len(rows), self.nnz, dtype=np.intp)    # dropped -> dump slot
        slot[keep] = inverse.ravel()
        self.slot = slot
        self._dropped = not bool(keep.all())
        self._pool = ArrayPool(capacity=4)
        self.indices = (uniq % n_rows).astype(np.int32)
        col_of = uniq // n_rows
        self.indptr = np.searchsorted(col_of, np.arange(n_cols + 1)).astype(np.int32)
        self.pattern = sp.csc_matrix((np.ones(self.nnz), self.indices, self.indptr), shape=shape)

    def __getstate__(self):
        state = self.__dict__.copy()
        del state["_pool"]
        return state

    def __setstate__(self, state):
        self.__dict__.update(state)
        self._pool = ArrayPool(capacity=4)

    def data(self, values: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """CSC data array (nnz,) from the contribution values (M,).

        Parameters
        ----------
        values : ndarray of shape (M,)
        out : ndarray of shape (nnz,), optional
            Written in place and returned. Without it the result is a fresh array (never
            shared with a later call).
        """
        values = np.asarray(values, dtype=np.float64)
        if values.shape != self.slot.shape:
            raise ValueError(f"expected {self.slot.size} contribution values, got shape "
                             f"{values.shape}")
        direct = (out is not None and not self._dropped and out.dtype == np.float64
                  and out.shape == (self.nnz,))
        if direct:
            out.fill(0.0)
            np.add.at(out, self.slot, values)
            return out
        summed = self._pool.empty(self.nnz + 1)     # last slot: dropped contributions
        summed.fill(0.0)
        np.add.at(summed, self.slot, values)
        if out is None:
            return summed[: self.nnz]
        out[:] = summed[: self.nnz]
        return out

    def dense_positions(self) -> np.ndarray:
        """:func:`dense_positions` of :attr:`pattern`, shape (nnz,)."""
        return dense_positions(self)

    def matrix(self, values: np.ndarray) -> sp.csc_matrix:
        """The assembled matrix as ``scipy.sparse.csc_matrix``."""
        return sp.csc_matrix((self.data(values), self.indices, self.indptr), shape=self.shape)
