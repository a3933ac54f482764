"""Rows appended one at a time to a numpy array, with amortised doubling: ``n`` appends copy O(n)
values in all, where ``np.array(list_of_rows)`` after every append copies O(n^2). What a long
episode accumulates (place nodes, their poses, revisits) is kept this way, so reading it whole
each step costs a view, not a rebuild.
"""

from __future__ import annotations

import numpy as np


class GrowingRows:
    """An ``(n, *shape)`` array of ``dtype`` that grows by appending rows.

    ``view`` is the current rows (a view into the buffer: writing into it changes the stored rows;
    after an append it may be a view of a buffer since replaced, so read it afresh).
    """

    def __init__(self, shape: tuple[int, ...] = (), dtype=float, capacity: int = 16):
        self._buffer = np.zeros((max(int(capacity), 1), *shape), dtype=dtype)
        self._n = 0

    def __len__(self) -> int:
        return self._n

    @property
    def view(self) -> np.ndarray:
        return self._buffer[: self._n]

    def append(self, row) -> None:
        if np.shape(row) != self._buffer.shape[1:]:
            raise ValueError(f"a row of shape {np.shape(row)}; these rows are {self._buffer.shape[1:]}")
        if self._n == len(self._buffer):
            grown = np.zeros((2 * self._n, *self._buffer.shape[1:]), dtype=self._buffer.dtype)
            grown[: self._n] = self._buffer
            self._buffer = grown
        self._buffer[self._n] = row
        self._n += 1
