"""One scene per (scenario, seed, episode), the same for every runner."""

from __future__ import annotations

import pytest

from sim.scene import SceneConfig, scene, stream_seed
from sim.sensors import SonarRing
from sim.world import SCENARIOS, World


def test_a_scene_depends_only_on_seed_and_episode() -> None:
    config = SceneConfig()
    assert scene(config, 4, 7) == scene(config, 4, 7)
    assert scene(config, 4, 7) != scene(config, 4, 8) != scene(config, 5, 7)
    assert [scene(config, 0, n).scenario for n in range(4)] == ["a", "b", "a", "b"]


def test_start_poses_are_jittered_around_the_scenario() -> None:
    start = scene(SceneConfig(scenarios=("b",)), 1, 0)
    nominal = SCENARIOS["b"]
    assert start.goal == nominal.goal
    assert 0 < abs(start.robot.x - nominal.robot.x) < 0.3
    assert isinstance(start.robot.x, float)  # plain floats: messages encode them
    still = scene(SceneConfig(jitter_position=0.0, jitter_heading=0.0), 1, 0)
    assert (still.robot, still.box) == (SCENARIOS["a"].robot, SCENARIOS["a"].box)


def test_streams_are_independent() -> None:
    seeds = {stream_seed(3, 2, stream) for stream in ("world", "sonar", "camera", "placement")}
    assert len(seeds) == 4
    with pytest.raises(ValueError, match="unknown scenario"):
        SceneConfig(scenarios=("z",))


def test_a_sonar_scan_depends_on_the_tick_not_on_earlier_scans() -> None:
    """A runner that scans only some ticks reads what one scanning every tick reads."""
    world = World()
    start = scene(SceneConfig(), 0, 0)
    world.reset(robot=start.robot, box=start.box, goal=start.goal, seed=start.world_seed)
    every, some = SonarRing(seed=9), SonarRing(seed=9)
    readings = {}
    for tick in range(6):
        readings[tick] = every.scan(world).ranges
        if tick in (2, 5):
            assert some.scan(world).ranges == readings[tick]
        world.step(0.1, 0.0)
    assert readings[0] != readings[1]  # fresh noise per tick
