"""The learned transition model (SPEC eq. 2), shared by every model-based learner.

Counts ``N(s, a, s')`` of observed transitions, and beside each count the sum of its rewards and
the number of times it terminated an episode (what Dyna-Q and prioritized sweeping replay; the
SSP planners read only the counts). Stored sparsely: memory grows with the number of
distinct transitions seen (plus a dense ``N(s, a)`` table the size of Q), never with
states x states, so the same code serves 432 states and 1,000,000.

Storage: one sorted ``int64`` array of keys ``(s * S + s') * A + a`` with parallel arrays of
counts, reward sums and termination counts, plus a dict of the keys first seen since the last
merge (a two-level log-structured layout). The key order groups rows by state, then next
state, then action, so every query the planners make (all transitions of a state, all actions
joining a pair of states) is a contiguous slice found by binary search. Merging is one
vectorised O(m) insert, done once O(m) new keys are waiting (amortised O(1) per key); the
planner's queries (:meth:`TransitionModel.rows` of some states,
:meth:`TransitionModel.best_actions`) read the waiting keys too, so a replan never pays a merge.
The other queries merge first.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import numpy.typing as npt

IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

_KEY_LIMIT = 2**62
"""Largest ``S * S * A`` the int64 keys can hold (with room for the ``+ A`` of range ends)."""


def concatenated_ranges(starts: IntArray, lengths: IntArray) -> IntArray:
    """``starts[0] .. starts[0]+lengths[0]-1, starts[1] ..`` as one array, vectorised."""
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    # A running index plus, for each range, the offset from its place in the output.
    return np.arange(total, dtype=np.int64) + np.repeat(starts - np.cumsum(lengths) + lengths,
                                                        lengths)


MERGE_MIN = 4096
"""New keys held in the dict before they are merged into the sorted arrays (at least)..."""
MERGE_FRACTION = 16
"""...or 1/16 of the merged keys: merging costs O(m), so it happens every O(m) new keys."""
PENDING_BYTES = 200
"""Approximate bytes of one not-yet-merged key (dict entry, list of 3 numbers)."""


class Transitions(NamedTuple):
    """Rows of the model, ordered by state, then next state, then action."""

    state: IntArray
    next_state: IntArray
    action: IntArray
    n: IntArray
    """``N(s, a, s')``, the number of times the row's transition was seen."""
    reward_sum: FloatArray
    """Sum of the rewards of the row's transitions (mean reward = reward_sum / count)."""
    terminal_count: IntArray
    """How many of the row's transitions terminated the episode."""


class Outcomes(NamedTuple):
    """The seen outcomes of one ``(s, a)``: what a Dyna or sweeping backup needs."""

    next_state: IntArray
    p: FloatArray
    """``P(s'|s, a)`` (eq. 2)."""
    reward: FloatArray
    """Mean reward of ``s --a--> s'``."""
    terminal: FloatArray
    """Fraction of ``s --a--> s'`` transitions that terminated the episode."""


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
        self._rewards: FloatArray = np.zeros(0, dtype=np.float64)
        self._terminals: IntArray = np.zeros(0, dtype=np.int64)
        self._pending: dict[int, list[float]] = {}  # key -> [count, reward sum, terminations]
        self._pending_by_state: dict[int, list[int]] = {}  # state -> its keys in _pending
        self._has_pending = np.zeros(n_states, dtype=bool)  # the keys of _pending_by_state
        self._reverse: tuple[IntArray, IntArray] | None = None
        self._outcomes: dict[int, Outcomes] = {}

    # ----------------------------------------------------------------------------- updates

    def observe(self, s: int, a: int, s_next: int, reward: float = 0.0,
                terminated: bool = False) -> None:
        """Count one transition ``s --a--> s_next``. O(log m) for m distinct transitions."""
        self._visits[s * self.n_actions + a] += 1
        self._outcomes.pop(s * self.n_actions + a, None)
        key = (s * self.n_states + s_next) * self.n_actions + a
        pending = self._pending.get(key)
        if pending is not None:
            pending[0] += 1
            pending[1] += reward
            pending[2] += terminated
            return
        i = int(np.searchsorted(self._keys, key))
        if i < self._keys.size and self._keys[i] == key:
            self._counts[i] += 1
            self._rewards[i] += reward
            self._terminals[i] += terminated
        else:
            self._pending[key] = [1, reward, int(terminated)]
            self._pending_by_state.setdefault(s, []).append(key)
            self._has_pending[s] = True

    def _merge(self) -> None:
        """Fold the keys first seen since the last merge into the sorted arrays."""
        if not self._pending:
            return
        keys = np.fromiter(sorted(self._pending), dtype=np.int64, count=len(self._pending))
        stats = np.array([self._pending[int(k)] for k in keys], dtype=np.float64)
        where = np.searchsorted(self._keys, keys)
        self._keys = np.insert(self._keys, where, keys)
        self._counts = np.insert(self._counts, where, stats[:, 0].astype(np.int64))
        self._rewards = np.insert(self._rewards, where, stats[:, 1])
        self._terminals = np.insert(self._terminals, where, stats[:, 2].astype(np.int64))
        self._pending.clear()
        self._pending_by_state.clear()
        self._has_pending[:] = False
        self._reverse = None

    def _merge_if_due(self) -> None:
        if len(self._pending) > max(MERGE_MIN, self._keys.size // MERGE_FRACTION):
            self._merge()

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
        arrays = (self._visits, self._has_pending, self._keys, self._counts, self._rewards,
                  self._terminals)
        return sum(x.nbytes for x in arrays) + PENDING_BYTES * len(self._pending)

    def count(self, s: int, a: int, s_next: int) -> int:
        """``N(s, a, s')``."""
        key = (s * self.n_states + s_next) * self.n_actions + a
        if key in self._pending:
            return int(self._pending[key][0])
        i = int(np.searchsorted(self._keys, key))
        return int(self._counts[i]) if i < self._keys.size and self._keys[i] == key else 0

    def probability(self, s: int, a: int, s_next: int) -> float:
        """``P(s'|s, a)`` of eq. 2 (``mu`` when ``(s, a)`` was never tried)."""
        visits = int(self._visits[s * self.n_actions + a])
        return self.count(s, a, s_next) / visits if visits else self.mu

    def successors(self, s: int, a: int) -> tuple[IntArray, FloatArray]:
        """Next states seen after ``(s, a)`` and their probabilities (empty if untried)."""
        outcomes = self.outcomes(s, a)
        return outcomes.next_state, outcomes.p

    def outcomes(self, s: int, a: int) -> Outcomes:
        """What was seen to follow ``(s, a)``: next states, probabilities, mean rewards and
        termination frequencies (all empty if untried).

        Cached per pair until the pair is observed again: Dyna and sweeping backups ask for
        the same pairs many times between real steps.
        """
        pair = s * self.n_actions + a
        cached = self._outcomes.get(pair)
        if cached is not None:
            return cached
        self._merge()
        span = self.n_states * self.n_actions
        lo, hi = np.searchsorted(self._keys, (s * span, (s + 1) * span))
        mine = lo + np.flatnonzero(self._keys[lo:hi] % self.n_actions == a)
        n = self._counts[mine]
        outcome = Outcomes((self._keys[mine] // self.n_actions) % self.n_states,
                           n / max(int(self._visits[pair]), 1),
                           self._rewards[mine] / n, self._terminals[mine] / n)
        self._outcomes[pair] = outcome
        return outcome

    def _row_indices(self, states: IntArray) -> IntArray:
        """Indices into the merged arrays of the rows of ``states`` (sorted, unique)."""
        span = self.n_states * self.n_actions
        lo = np.searchsorted(self._keys, states * span)
        hi = np.searchsorted(self._keys, (states + 1) * span)
        return concatenated_ranges(lo, hi - lo)

    def rows(self, states: npt.ArrayLike | None = None) -> Transitions:
        """The rows of ``states`` (sorted, unique), or of every state when None, in key order.

        Reads the not-yet-merged keys of those states instead of merging them all.
        """
        if states is None:
            self._merge()
            return self._rows(self._keys, self._counts, self._rewards, self._terminals)
        self._merge_if_due()
        states = np.asarray(states, dtype=np.int64)
        index = self._row_indices(states)
        keys, counts = self._keys[index], self._counts[index]
        rewards, terminals = self._rewards[index], self._terminals[index]
        waiting = self._pending_keys(states)
        if waiting:
            stats = np.array([self._pending[k] for k in waiting], dtype=np.float64)
            keys = np.r_[keys, np.array(waiting, dtype=np.int64)]
            order = np.argsort(keys, kind="stable")
            keys = keys[order]
            counts = np.r_[counts, stats[:, 0].astype(np.int64)][order]
            rewards = np.r_[rewards, stats[:, 1]][order]
            terminals = np.r_[terminals, stats[:, 2].astype(np.int64)][order]
        return self._rows(keys, counts, rewards, terminals)

    def _pending_keys(self, states: IntArray) -> list[int]:
        """The not-yet-merged keys of ``states``."""
        if not self._pending_by_state:
            return []
        hit = states[self._has_pending[states]]
        return [key for s in hit.tolist() for key in self._pending_by_state[s]]

    def _rows(self, keys: IntArray, counts: IntArray, rewards: FloatArray,
              terminals: IntArray) -> Transitions:
        pair, action = np.divmod(keys, self.n_actions)
        state, next_state = np.divmod(pair, self.n_states)
        return Transitions(state, next_state, action, counts, rewards, terminals)

    def best_actions(
        self, states: npt.ArrayLike, next_states: npt.ArrayLike
    ) -> tuple[IntArray, FloatArray]:
        """For each pair ``(s, s')``: ``argmax_a P(s'|s, a)`` (ties: lowest action) and its P.

        Pairs never seen give action -1 and probability 0. This is the per-hop rule of eq. 3.
        Reads the not-yet-merged keys instead of merging them.
        """
        self._merge_if_due()
        states = np.asarray(states, dtype=np.int64)
        next_states = np.asarray(next_states, dtype=np.int64)
        best_action = np.full(states.size, -1, dtype=np.int64)
        best_p = np.zeros(states.size, dtype=np.float64)
        first = (states * self.n_states + next_states) * self.n_actions
        size = self._keys.size
        start = np.searchsorted(self._keys, first)
        for k in range(self.n_actions if size else 0):  # a pair's rows come in action order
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
        if self._pending_by_state:
            for i in np.flatnonzero(self._has_pending[states]).tolist():
                self._best_pending(i, int(first[i]), int(states[i]), best_action, best_p)
        return best_action, best_p

    def _best_pending(self, i: int, first: int, s: int, best_action: IntArray,
                      best_p: FloatArray) -> None:
        """Let the not-yet-merged rows of query ``i`` compete (ties: lowest action)."""
        for a in range(self.n_actions):
            stats = self._pending.get(first + a)
            if stats is None:
                continue
            p = stats[0] / self._visits[s * self.n_actions + a]
            if p > best_p[i] or (p == best_p[i] and a < best_action[i]):
                best_action[i], best_p[i] = a, p

    def predecessors(self, s_next: int) -> tuple[IntArray, IntArray]:
        """States and actions seen to lead to ``s_next`` (for backward sweeps)."""
        self._merge()
        if self._reverse is None:
            next_of_row = (self._keys // self.n_actions) % self.n_states
            order = np.argsort(next_of_row, kind="stable")
            self._reverse = (order, next_of_row[order])
        order, sorted_next = self._reverse
        lo, hi = np.searchsorted(sorted_next, [s_next, s_next + 1])
        pair = self._keys[order[lo:hi]] // self.n_actions
        return pair // self.n_states, self._keys[order[lo:hi]] % self.n_actions

    # ----------------------------------------------------------------------------- state

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The model as arrays; ``N(s, a)`` is derived again on load."""
        self._merge()
        return {"model_keys": self._keys.copy(), "model_counts": self._counts.copy(),
                "model_rewards": self._rewards.copy(), "model_terminals": self._terminals.copy()}

    @classmethod
    def from_arrays(
        cls, n_states: int, n_actions: int, arrays: dict[str, np.ndarray], *, mu: float
    ) -> TransitionModel:
        """Rebuild a model saved by :meth:`to_arrays`, checking that the arrays are sane."""
        model = cls(n_states, n_actions, mu=mu)
        keys, counts, rewards, terminals = (
            np.asarray(arrays[name]) for name in
            ("model_keys", "model_counts", "model_rewards", "model_terminals"))
        if (keys.ndim != 1 or any(x.shape != keys.shape for x in (counts, rewards, terminals))
                or keys.dtype != np.int64 or counts.dtype != np.int64
                or rewards.dtype != np.float64 or terminals.dtype != np.int64):
            raise ValueError("model arrays must be int64 keys, counts, terminations and float64 "
                             "rewards, all vectors of one length")
        if keys.size and (keys[0] < 0 or keys[-1] >= n_states * n_states * n_actions
                          or np.any(np.diff(keys) <= 0) or np.any(counts < 1)
                          or np.any(terminals < 0) or np.any(terminals > counts)
                          or not np.all(np.isfinite(rewards))):
            raise ValueError("model keys must be sorted, unique and in range, counts >= 1, "
                             "0 <= terminations <= counts, rewards finite")
        model._keys, model._counts = keys.copy(), counts.copy()
        model._rewards, model._terminals = rewards.copy(), terminals.copy()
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
        """A model holding the given counts (duplicates add up, rewards 0): for tests and
        benchmarks that need a model of a known shape without simulating it."""
        s, a, s2, n = (np.asarray(x, dtype=np.int64) for x in (state, action, next_state, count))
        for name, values, bound in (("state", s, n_states), ("action", a, n_actions),
                                    ("next_state", s2, n_states)):
            if values.size and (values.min() < 0 or values.max() >= bound):
                raise ValueError(f"{name} indices must be in [0, {bound})")
        if np.any(n < 1):
            raise ValueError("counts must be >= 1")
        keys, inverse = np.unique((s * n_states + s2) * n_actions + a, return_inverse=True)
        counts = np.bincount(inverse, weights=n).astype(np.int64)
        return cls.from_arrays(n_states, n_actions, {
            "model_keys": keys, "model_counts": counts,
            "model_rewards": np.zeros(keys.size), "model_terminals": np.zeros_like(counts)},
            mu=mu)
