"""Seeds of episodes: every random stream of a run from explicit integers, never the clock."""

from __future__ import annotations

import numpy as np


def episode_seed(base_seed: int, episode: int, *streams: int) -> int:
    """The seed of episode number ``episode`` of a run seeded ``base_seed`` (``streams``:
    further indices, one independent seed per value, e.g. one per noise source of a scene).

    Seeding every episode from ``(base_seed, episode)`` makes a run of 10 episodes twice the
    same as one of 20, a resumed learner continue the same run, and an episode's scene
    independent of the episodes before it.
    """
    return int(np.random.SeedSequence([base_seed, episode, *streams]).generate_state(1)[0])
