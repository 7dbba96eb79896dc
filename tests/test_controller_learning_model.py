"""The learned transition model: counts, eq. 2 probabilities, queries, saved arrays."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from controller.learning import TransitionModel

transitions = st.lists(st.tuples(st.integers(0, 5), st.integers(0, 2), st.integers(0, 5),
                                 st.floats(-1, 1), st.booleans()), max_size=60)


def observed(steps: list) -> TransitionModel:
    model = TransitionModel(6, 3)
    for s, a, s2, r, done in steps:
        model.observe(s, a, s2, r, done)
    return model


@settings(max_examples=100, deadline=None)
@given(transitions)
def test_probabilities_of_each_tried_pair_sum_to_one(steps: list) -> None:
    model = observed(steps)
    for s in range(6):
        for a in range(3):
            total = sum(model.probability(s, a, s2) for s2 in range(6))
            if model.visits[s, a]:
                assert total == pytest.approx(1.0)
                next_states, p = model.successors(s, a)
                assert p.sum() == pytest.approx(1.0) and np.all(p > 0)
                assert set(next_states.tolist()) == {x[2] for x in steps if x[:2] == (s, a)}
            else:
                assert total == pytest.approx(6 * model.mu)


@settings(max_examples=100, deadline=None)
@given(transitions)
def test_counts_rewards_and_terminations_match_a_dense_tally(steps: list) -> None:
    model = observed(steps)
    rows = model.rows()
    keys = list(zip(rows.state.tolist(), rows.action.tolist(), rows.next_state.tolist(),
                    strict=True))
    assert keys == sorted(set(keys), key=lambda k: (k[0], k[2], k[1]))
    for i, (s, a, s2) in enumerate(keys):
        mine = [x for x in steps if x[:3] == (s, a, s2)]
        assert rows.n[i] == len(mine) == model.count(s, a, s2)
        assert rows.reward_sum[i] == pytest.approx(sum(x[3] for x in mine))
        assert rows.terminal_count[i] == sum(x[4] for x in mine)
    assert model.n_transitions == len(keys)
    assert model.visits.sum() == len(steps)


@settings(max_examples=50, deadline=None)
@given(transitions)
def test_predecessors_and_best_actions(steps: list) -> None:
    model = observed(steps)
    for s2 in range(6):
        states, actions = model.predecessors(s2)
        assert set(zip(states.tolist(), actions.tolist(), strict=True)) == {
            (x[0], x[1]) for x in steps if x[2] == s2}
    pairs = [(s, s2) for s in range(6) for s2 in range(6)]
    best, p = model.best_actions([s for s, _ in pairs], [s2 for _, s2 in pairs])
    for (s, s2), a, prob in zip(pairs, best, p, strict=True):
        expected = [model.probability(s, b, s2) if model.visits[s, b] else 0.0
                    for b in range(3)]
        if max(expected) == 0.0:
            assert a == -1 and prob == 0.0
        else:
            assert a == int(np.argmax(expected)) and prob == pytest.approx(max(expected))


def test_arrays_round_trip_and_are_checked() -> None:
    model = observed([(0, 1, 2, 0.5, True), (0, 1, 2, 0.0, False), (3, 0, 3, -1.0, False)])
    arrays = model.to_arrays()
    copy = TransitionModel.from_arrays(6, 3, arrays, mu=1e-6)
    np.testing.assert_array_equal(copy.visits, model.visits)
    for mine, theirs in zip(copy.rows(), model.rows(), strict=True):
        np.testing.assert_array_equal(mine, theirs)
    broken = {**arrays, "model_keys": arrays["model_keys"][::-1].copy()}
    with pytest.raises(ValueError, match="sorted"):
        TransitionModel.from_arrays(6, 3, broken, mu=1e-6)
    with pytest.raises(ValueError, match="int64"):
        TransitionModel.from_arrays(6, 3, {**arrays, "model_counts": np.ones(1)}, mu=1e-6)


def test_memory_grows_with_transitions_seen_not_states_squared() -> None:
    model = TransitionModel(1_000_000, 4)
    before = model.nbytes
    for s in range(1000):
        model.observe(s, 0, s + 1)
    model.rows()
    assert model.n_transitions == 1000
    assert model.nbytes - before == 1000 * 4 * 8  # keys, counts, rewards, terminations


def test_bad_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="mu"):
        TransitionModel(3, 2, mu=0.0)
    with pytest.raises(ValueError, match="too large"):
        TransitionModel(3_000_000_000, 4)
    with pytest.raises(ValueError, match="next_state"):
        TransitionModel.from_counts(3, 2, [0], [0], [3], [1])


@settings(max_examples=60, deadline=None)
@given(transitions, transitions, st.lists(st.integers(0, 5), min_size=1, unique=True))
def test_queries_read_keys_not_yet_merged(first: list, later: list, states: list) -> None:
    """rows(states) and best_actions see new keys before a merge exactly as after it."""
    model = observed(first)
    model.rows()  # merge what is there
    for s, a, s2, r, done in later:
        model.observe(s, a, s2, r, done)
    chosen = np.array(sorted(states))
    before = model.rows(chosen)
    pairs = [(s, s2) for s in chosen.tolist() for s2 in range(6)]
    best_before = model.best_actions([p[0] for p in pairs], [p[1] for p in pairs])
    everything = model.rows()  # forces the merge
    mine = np.isin(everything.state, chosen)
    for column, merged in zip(before, everything, strict=True):
        np.testing.assert_array_equal(column, merged[mine])
    best_after = model.best_actions([p[0] for p in pairs], [p[1] for p in pairs])
    for x, y in zip(best_before, best_after, strict=True):
        np.testing.assert_array_equal(x, y)
