"""The Gymnasium envs of the learned sub-tasks, registered on ``import sim``."""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import sim  # noqa: F401 - registers the envs
from controller.task import Discretiser, Primitive
from controller.task.frame import TaskFrame
from sim.envs import TaskSim
from sim.scene import scene
from sim.world import Pose

ENVS = [
    ("sspql/BoxPushApproach-v0", {"initial_config": "a"}),
    ("sspql/BoxPushApproach-v0", {"initial_config": "b"}),
    ("sspql/BoxPushTurn-v0", {}),
]


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_env_checker_passes(env_id: str, kwargs: dict[str, Any]) -> None:
    env = gym.make(env_id, **kwargs)
    try:
        check_env(env.unwrapped, skip_render_check=True)
    finally:
        env.close()


def rollout(env: gym.Env, seed: int, actions: list[int]) -> list[tuple[int, float, bool, int]]:
    observation, info = env.reset(seed=seed)
    trace = [(int(observation), 0.0, False, info["ticks"])]
    for action in actions:
        observation, reward, terminated, truncated, info = env.step(action)
        trace.append((int(observation), float(reward), bool(terminated), info["ticks"]))
        if terminated or truncated:
            break
    return trace


@pytest.mark.parametrize(("env_id", "kwargs"), ENVS)
def test_same_seed_same_episode(env_id: str, kwargs: dict[str, Any]) -> None:
    actions = [int(a) for a in np.random.default_rng(7).integers(0, 4, 25)]
    first, second = gym.make(env_id, **kwargs), gym.make(env_id, **kwargs)
    try:
        assert rollout(first, 3, actions) == rollout(second, 3, actions)
        assert rollout(first, 3, actions) != rollout(first, 4, actions)
    finally:
        first.close()
        second.close()


def test_approach_spaces_reward_and_termination() -> None:
    env = gym.make("sspql/BoxPushApproach-v0", initial_config="b")
    disc = Discretiser()
    try:
        assert env.observation_space == gym.spaces.Discrete(432)
        assert env.action_space == gym.spaces.Discrete(4)
        assert env.spec is not None and env.spec.max_episode_steps == 500
        observation, info = env.reset(seed=0)
        assert not disc.in_region_a(int(observation))
        assert info["state"] == observation  # the observation is the perceived state
        rng = np.random.default_rng(0)
        previous = info["state"]
        for _ in range(60):
            observation, reward, terminated, truncated, info = env.step(int(rng.integers(4)))
            outcome = disc.approach_outcome(int(observation), previous)  # shaping included
            assert (reward, terminated) == tuple(outcome)
            assert info["success"] == terminated  # approach ends only in region "A"
            previous = info["state"]
            if terminated or truncated:
                break
    finally:
        env.close()


def test_turn_starts_in_region_a_and_ends_on_success_or_leaving() -> None:
    env = gym.make("sspql/BoxPushTurn-v0")
    disc = Discretiser()
    try:
        assert env.observation_space == gym.spaces.Discrete(24)
        for seed in range(5):
            observation, info = env.reset(seed=seed)
            assert disc.in_region_a(info["state"])
            assert observation == disc.turn_index(info["state"])
            assert observation not in disc.turn_goal_states()
            previous = info["state"]
            for _ in range(60):  # more than a full turn left
                observation, reward, terminated, _, info = env.step(2)
                outcome = disc.turn_outcome(info["state"], previous)
                assert (reward, terminated) == tuple(outcome)
                previous = info["state"]
                if terminated:
                    assert info["success"] == disc.in_region_a(info["state"])
                    break
            assert terminated  # turning in place reaches heading sector 0 or leaves "A"
    finally:
        env.close()


def test_turn_states_keep_region_a_within_its_margin() -> None:
    """A robot just outside "A" is in "A" for a step that started there (the turn's
    hysteresis), and outside it for any other caller."""
    task_sim = TaskSim()
    start = scene(task_sim.config.scene, 0, 0)
    frame = TaskFrame.from_points((start.box.x, start.box.y), start.goal)
    bearing = math.radians(145.0)  # 0.04 m past the 150-degree side of "A", at 0.5 m
    x, y = frame.inverse_point(0.5 * math.cos(bearing), 0.5 * math.sin(bearing))
    heading = frame.inverse_heading(0.0)
    task_sim.place(dataclasses.replace(start, robot=Pose(x, y, heading)))
    task_sim.perceive_truth(np.random.default_rng(0), 1e-6)
    disc = task_sim.discretiser
    inside = disc.compose(0, 5, 0)
    assert disc.parts(task_sim.state()) == (0, 4, 0)
    assert disc.parts(task_sim.state(previous=inside)) == (0, 5, 0)


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="initial_config"):
        gym.make("sspql/BoxPushApproach-v0", initial_config="c")
    env = gym.make("sspql/BoxPushApproach-v0")
    try:
        env.reset(seed=0)
        with pytest.raises(ValueError, match="action"):
            env.unwrapped.step(4)
    finally:
        env.close()



@pytest.mark.parametrize("along", [0.31, -0.31, 0.0])
def test_a_primitive_is_measured_in_the_odometry_the_perception_corrects(along: float) -> None:
    """Pinned against a wall, the wheels slip and the stall-aware odometry takes the counted
    motion back (a correction of the raw odometry that stays). A primitive started from the
    raw odometry but driven by the corrected one found a forward target 0.31 m "behind" it
    already reached and ended at once (the robot stayed pinned for hundreds of steps), or
    drove twice as far. Here such a correction (``along`` the heading, m) is set directly;
    the drive must still cover its 0.3 m."""
    task_sim = TaskSim()
    start = scene(task_sim.config.scene, 0, 0)
    task_sim.place(start)  # configuration "a": facing the open room
    task_sim.perceive_truth(np.random.default_rng(0), 0.05)
    theta = start.robot.theta
    # what a stall's taken-back motion leaves behind
    task_sim.perception.odometry._shift(along * math.cos(theta), along * math.sin(theta))
    world = task_sim.world
    before = (world.robot.x, world.robot.y)
    assert task_sim.run(Primitive.FORWARD)
    moved = math.hypot(world.robot.x - before[0], world.robot.y - before[1])
    assert moved == pytest.approx(0.3, abs=0.03)
