"""The learned transition model (SPEC eq. 2), shared by every model-based learner.

Counts ``N(s, a, s')`` of observed transitions, stored sparsely: memory grows with the number of
distinct transitions seen (plus a dense ``N(s, a)`` table the size of Q), never with
states x states, so the same code serves 432 states and 1,000,000.

Storage: one sorted ``int64`` array of keys ``(s * S + s') * A + a`` with a parallel array of
counts, plus a small dict of keys first seen since the last merge. The key order groups rows by
state, then next state, then action, so every query the planners make (all transitions of a
state, all actions joining a pair of states) is a contiguous slice found by binary search, and
merging new keys is one vectorised insert.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

_KEY_LIMIT = 2**62
"""Largest ``S * S * A`` the int64 keys can hold (with room for the ``+ A`` of range ends)."""


class Transitions(NamedTuple):
    """Rows of the model, ordered by state, then next state, then action (all ``int64``)."""

    state: IntArray
    next_state: IntArray
    action: IntArray
    count: IntArray


class TransitionModel:
    """Counts of observed transitions and the probabilities of SPEC eq. 2.

    ``P(s'|s, a) = N(s, a, s') / N(s, a)`` when ``N(s, a) > 0``, else ``mu`` for every ``s'``.
    Indices are not validated here: the agents check them once, at their public API.
    """

    def __init__(self, n_states: int, n_actions: int, *, mu: float = 1e-6) -> None:
        if n_states < 1 or n_actions < 1:
            raise ValueError(f"model needs n_states >= 1 and n_actions >= 1, got "
                             f"{n_states} and {n_actions}")
        if n_states * n_states * n_actions > _KEY_LIMIT:
            raise ValueError(f"n_states={n_states} x n_actions={n_actions} is too large for "
                             "the model's int64 transition keys")
        if not 0.0 < mu < 1.0:
            raise ValueError(f"mu must be in (0, 1), got {mu}")
        self.n_states = n_states
        self.n_actions = n_actions
        self.mu = mu
        self._visits: IntArray = np.zeros(n_states * n_actions, dtype=np.int64)
        self._keys: IntArray = np.zeros(0, dtype=np.int64)
        self._counts: IntArray = np.zeros(0, dtype=np.int64)
        self._pending: dict[int, int] = {}
        self._reverse: tuple[IntArray, IntArray] | None = None

    # ----------------------------------------------------------------------------- updates

    def observe(self, s: int, a: int, s_next: int) -> None:
        """Count one transition ``s --a--> s_next``. O(log m) for m distinct transitions."""
        self._visits[s * self.n_actions + a] += 1
        key = (s * self.n_states + s_next) * self.n_actions + a
        pending = self._pending.get(key)
        if pending is not None:
            self._pending[key] = pending + 1
            return
        i = int(np.searchsorted(self._keys, key))
        if i < self._keys.size and self._keys[i] == key:
            self._counts[i] += 1
        else:
            self._pending[key] = 1

    def _merge(self) -> None:
        """Fold the keys first seen since the last merge into the sorted arrays."""
        if not self._pending:
            return
        keys = np.fromiter(sorted(self._pending), dtype=np.int64, count=len(self._pending))
        counts = np.fromiter((self._pending[int(k)] for k in keys), dtype=np.int64,
                             count=keys.size)
        where = np.searchsorted(self._keys, keys)
        self._keys = np.insert(self._keys, where, keys)
        self._counts = np.insert(self._counts, where, counts)
        self._pending.clear()
        self._reverse = None

    # ----------------------------------------------------------------------------- queries

    @property
    def visits(self) -> IntArray:
        """``N(s, a)`` as a read-only ``(n_states, n_actions)`` array."""
        view = self._visits.reshape(self.n_states, self.n_actions).view()
        view.flags.writeable = False
        return view

    @property
    def n_transitions(self) -> int:
        """Number of distinct ``(s, a, s')`` seen: what the model's memory grows with."""
        return self._keys.size + len(self._pending)

    @property
    def nbytes(self) -> int:
        """Bytes held by the model's arrays (the pending dict is bounded by one merge)."""
        return self._visits.nbytes + self._keys.nbytes + self._counts.nbytes

    def count(self, s: int, a: int, s_next: int) -> int:
        """``N(s, a, s')``."""
        self._merge()
        key = (s * self.n_states + s_next) * self.n_actions + a
        i = int(np.searchsorted(self._keys, key))
        return int(self._counts[i]) if i < self._keys.size and self._keys[i] == key else 0

    def probability(self, s: int, a: int, s_next: int) -> float:
        """``P(s'|s, a)`` of eq. 2 (``mu`` when ``(s, a)`` was never tried)."""
        visits = int(self._visits[s * self.n_actions + a])
        return self.count(s, a, s_next) / visits if visits else self.mu

    def successors(self, s: int, a: int) -> tuple[IntArray, FloatArray]:
        """Next states seen after ``(s, a)`` and their probabilities (empty if untried)."""
        rows = self.rows(np.array([s]))
        mine = rows.action == a
        visits = self._visits[s * self.n_actions + a]
        return rows.next_state[mine], rows.count[mine] / max(int(visits), 1)

    def row_indices(self, states: npt.ArrayLike) -> IntArray:
        """Indices (into the merged arrays) of every row whose state is in ``states``.

        ``states`` must be sorted and unique; the result is in key order.
        """
        self._merge()
        states = np.asarray(states, dtype=np.int64)
        span = self.n_states * self.n_actions
        lo = np.searchsorted(self._keys, states * span)
        hi = np.searchsorted(self._keys, (states + 1) * span)
        lengths = hi - lo
        total = int(lengths.sum())
        if total == 0:
            return np.zeros(0, dtype=np.int64)
        # Concatenated ranges lo[i] .. hi[i]: a running index plus a per-range offset.
        offsets = np.repeat(lo - np.cumsum(lengths) + lengths, lengths)
        return np.arange(total, dtype=np.int64) + offsets

    def rows(self, states: npt.ArrayLike | None = None) -> Transitions:
        """The rows of ``states`` (sorted, unique), or of every state when None."""
        self._merge()
        if states is None:
            return self._decode(self._keys, self._counts)
        index = self.row_indices(states)
        return self._decode(self._keys[index], self._counts[index])

    def _decode(self, keys: IntArray, counts: IntArray) -> Transitions:
        pair, action = np.divmod(keys, self.n_actions)
        state, next_state = np.divmod(pair, self.n_states)
        return Transitions(state, next_state, action, counts)

    def best_actions(
        self, states: npt.ArrayLike, next_states: npt.ArrayLike
    ) -> tuple[IntArray, FloatArray]:
        """For each pair ``(s, s')``: ``argmax_a P(s'|s, a)`` (ties: lowest action) and its P.

        Pairs never seen give action -1 and probability 0. This is the per-hop rule of eq. 3.
        """
        self._merge()
        states = np.asarray(states, dtype=np.int64)
        next_states = np.asarray(next_states, dtype=np.int64)
        best_action = np.full(states.size, -1, dtype=np.int64)
        best_p = np.zeros(states.size, dtype=np.float64)
        size = self._keys.size
        if size == 0:
            return best_action, best_p
        first = (states * self.n_states + next_states) * self.n_actions
        start = np.searchsorted(self._keys, first)
        for k in range(self.n_actions):  # a pair has at most n_actions rows, in action order
            row = start + k
            valid = row < size
            row = np.where(valid, row, 0)
            action = self._keys[row] - first
            inside = valid & (action >= 0) & (action < self.n_actions)
            action = np.where(inside, action, 0)
            visits = self._visits[states * self.n_actions + action]
            p = np.where(inside, self._counts[row] / np.maximum(visits, 1), 0.0)
            better = p > best_p
            best_action[better] = action[better]
            best_p[better] = p[better]
        return best_action, best_p

    def predecessors(self, s_next: int) -> tuple[IntArray, IntArray]:
        """States and actions seen to lead to ``s_next`` (for backward sweeps)."""
        self._merge()
        if self._reverse is None:
            next_of_row = (self._keys // self.n_actions) % self.n_states
            order = np.argsort(next_of_row, kind="stable")
            self._reverse = (order, next_of_row[order])
        order, sorted_next = self._reverse
        lo, hi = np.searchsorted(sorted_next, [s_next, s_next + 1])
        rows = self._decode(self._keys[order[lo:hi]], self._counts[order[lo:hi]])
        return rows.state, rows.action

    # ----------------------------------------------------------------------------- state

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The counts as arrays (keys and counts); ``N(s, a)`` is derived on load."""
        self._merge()
        return {"model_keys": self._keys.copy(), "model_counts": self._counts.copy()}

    @classmethod
    def from_arrays(
        cls, n_states: int, n_actions: int, arrays: dict[str, np.ndarray], *, mu: float
    ) -> TransitionModel:
        """Rebuild a model saved by :meth:`to_arrays`, checking that the arrays are sane."""
        model = cls(n_states, n_actions, mu=mu)
        keys = np.asarray(arrays["model_keys"])
        counts = np.asarray(arrays["model_counts"])
        if keys.dtype != np.int64 or counts.dtype != np.int64 or keys.shape != counts.shape \
                or keys.ndim != 1:
            raise ValueError("model arrays must be two int64 vectors of equal length")
        if keys.size and (keys[0] < 0 or keys[-1] >= n_states * n_states * n_actions
                          or np.any(np.diff(keys) <= 0) or np.any(counts < 1)):
            raise ValueError("model keys must be sorted, unique and in range, counts >= 1")
        model._keys, model._counts = keys.copy(), counts.copy()
        sa = (keys // (n_states * n_actions)) * n_actions + keys % n_actions
        model._visits = np.bincount(sa, weights=counts, minlength=n_states * n_actions
                                    ).astype(np.int64)
        return model

    @classmethod
    def from_counts(
        cls,
        n_states: int,
        n_actions: int,
        state: npt.ArrayLike,
        action: npt.ArrayLike,
        next_state: npt.ArrayLike,
        count: npt.ArrayLike,
        *,
        mu: float = 1e-6,
    ) -> TransitionModel:
        """A model holding the given counts (duplicates add up): for tests and benchmarks."""
        s, a, s2, n = (np.asarray(x, dtype=np.int64) for x in (state, action, next_state, count))
        for name, values, bound in (("state", s, n_states), ("action", a, n_actions),
                                    ("next_state", s2, n_states)):
            if values.size and (values.min() < 0 or values.max() >= bound):
                raise ValueError(f"{name} indices must be in [0, {bound})")
        if np.any(n < 1):
            raise ValueError("counts must be >= 1")
        keys, inverse = np.unique((s * n_states + s2) * n_actions + a, return_inverse=True)
        counts = np.bincount(inverse, weights=n).astype(np.int64)
        return cls.from_arrays(n_states, n_actions,
                               {"model_keys": keys, "model_counts": counts}, mu=mu)
