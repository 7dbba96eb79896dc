"""Shared examples for the learning tests (not a test module)."""

from __future__ import annotations

from controller.learning import TransitionModel

CHAIN_MOVES = {  # action -> [(displacement, count out of 10)]: SPEC's worked example, Fig. 3 (b)
    0: [(+1, 9), (0, 1)],
    1: [(-1, 9), (0, 1)],
    2: [(+2, 6), (+1, 3), (0, 1)],
    3: [(-2, 6), (-1, 3), (0, 1)],
}
CHAIN_COSTS = [1.0, 1.0, 1.5, 1.5]


def chain_model() -> TransitionModel:
    """s1..s5 (indices 0..4) with the exact probabilities of Fig. 3 as counts out of 10."""
    rows = [(s, a, min(max(s + d, 0), 4), n)
            for s in range(5) for a, moves in CHAIN_MOVES.items() for d, n in moves]
    s, a, s2, n = zip(*rows, strict=True)
    return TransitionModel.from_counts(5, 4, s, a, s2, n)
