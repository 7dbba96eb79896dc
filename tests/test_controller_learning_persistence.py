"""Saving and loading agents: exact round trips, atomic writes, refusal of bad files."""

from __future__ import annotations

import io
import json
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest

from controller.learning import (
    Agent,
    SSPAgent,
    SSPQLAgent,
    agent_from_state,
    decode_state,
    encode_state,
    load_agent,
    make_agent,
    train,
)

PARAMS = [("qlearning", {}), ("sspql", {}), ("sspql", {"replan": "step", "omega": 0.4}),
          ("sspql", {"goal_rule": "terminal", "action_costs": [1.0, 2.0, 1.0, 2.0]}),
          ("sspql_exact", {"replan": 3}), ("dyna_q", {"n_planning": 3}),
          ("prioritized_sweeping", {"n_backups": 2})]


def trained(name: str, params: dict) -> tuple[Agent, gym.Env]:
    env = gym.make("FrozenLake-v1")
    agent = make_agent(name, 16, 4, seed=3, **params)
    train(agent, env, 40)
    return agent, env


def run(agent: Agent, steps: int, seed: int) -> list[int]:
    """Identical interaction for two agents: the world's randomness is the test's own."""
    world = np.random.default_rng(seed)
    actions, s = [], 0
    for step in range(steps):
        a = agent.act(s)
        actions.append(a)
        s_next = int(world.integers(16))
        agent.observe(s, a, float(s_next == 15), s_next, s_next in (5, 15))
        if s_next in (5, 15) or step % 17 == 16:
            agent.end_episode()
            s = 0
        else:
            s = s_next
    return actions


@pytest.mark.parametrize(("name", "params"), PARAMS)
def test_round_trip_mid_episode_restores_behaviour_exactly(name: str, params: dict,
                                                           tmp_path: Path) -> None:
    agent, _ = trained(name, params)
    run(agent, 5, seed=1)  # stop in the middle of an episode
    agent.save(tmp_path / "agent.npz")
    copy = load_agent(tmp_path / "agent.npz")
    assert type(copy) is type(agent) and copy.config == agent.config
    assert (copy.episodes, copy.steps, copy.seed) == (agent.episodes, agent.steps, agent.seed)
    assert run(copy, 300, seed=2) == run(agent, 300, seed=2)
    np.testing.assert_array_equal(copy.q, agent.q)
    if isinstance(agent, SSPAgent) and isinstance(copy, SSPAgent):
        for key, array in agent.plan.to_arrays().items():
            np.testing.assert_array_equal(copy.plan.to_arrays()[key], array)


def test_state_dict_and_bytes_round_trip_given_goals() -> None:
    agent = make_agent("sspql", 6, 2, seed=5, goal_states=[4, 5])
    run_small = [(0, 1, 0.0, 4, True), (1, 0, 0.0, 2, False)]
    for s, a, r, s2, done in run_small:
        agent.observe(s, a, r, s2, done)
    agent.end_episode()
    copy = agent_from_state(decode_state(encode_state(agent.state_dict())))
    assert isinstance(copy, SSPQLAgent)
    assert copy.goals.states.tolist() == [4, 5] and not copy.goals.learned
    assert [copy.act(s) for s in range(6)] == [agent.act(s) for s in range(6)]


def test_rng_state_can_be_read_and_set() -> None:
    agent = make_agent("qlearning", 3, 4, seed=1)
    state = agent.rng_state
    first = [agent.act(0) for _ in range(20)]
    agent.rng_state = json.loads(json.dumps(state))
    assert [agent.act(0) for _ in range(20)] == first
    with pytest.raises(ValueError, match="state"):
        agent.rng_state = {"bit_generator": "MT19937"}


def test_save_is_atomic_and_leaves_no_temporary(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "agent.npz"
    agent = make_agent("sspql", 4, 2)
    agent.save(path)
    before = path.read_bytes()
    agent.observe(0, 1, 1.0, 3, True)

    def crash(*_: object) -> None:
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", crash)
    with pytest.raises(OSError, match="disk full"):
        agent.save(path)
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["agent.npz"]


def npz(**arrays: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.savez(buffer, allow_pickle=False, **arrays)
    return buffer.getvalue()


def header(**meta: object) -> np.ndarray:
    return np.frombuffer(json.dumps(meta).encode(), dtype=np.uint8)


def good_bytes() -> bytes:
    return encode_state(make_agent("sspql", 4, 2).state_dict())


@pytest.mark.parametrize(("data", "match"), [
    (b"", "not a readable"),
    (b"not a zip file at all", "not a readable"),
    (good_bytes()[: len(good_bytes()) // 2], "not a readable"),
    (npz(weights=np.ones(3)), "no header"),
    (npz(header=header(format="something-else", version=1)), "another format"),
    (npz(header=np.frombuffer(b"\xff\xfe", dtype=np.uint8)), "not a readable"),
    (npz(header=header(format="sspql-agent", version=99)), "version 99"),
    (npz(header=header(format="sspql-agent", version=1, learner="sarsa", n_states=4,
                       n_actions=2, seed=0, config={})), "unknown learner"),
])
def test_corrupt_truncated_or_foreign_files_are_refused(data: bytes, match: str,
                                                        tmp_path: Path) -> None:
    path = tmp_path / "agent.npz"
    path.write_bytes(data)
    with pytest.raises(ValueError, match=match):
        load_agent(path)


def test_tampered_arrays_are_refused() -> None:
    state = make_agent("sspql", 4, 2).state_dict()
    state.arrays["q"] = np.zeros((4, 3))
    with pytest.raises(ValueError, match="'q'"):
        agent_from_state(state)
    state = make_agent("sspql", 4, 2).state_dict()
    state.arrays["plan_hop_p"] = np.full(4, 2.0)
    with pytest.raises(ValueError, match="plan"):
        agent_from_state(state)
    state = make_agent("sspql", 4, 2).state_dict()
    state.meta["config"]["gamma"] = 7.0
    with pytest.raises(ValueError, match="gamma"):
        agent_from_state(state)
