"""The best achievable steps of the discretised sub-tasks: a model sampled from the simulator,
solved by value iteration, and the resulting policy run in the simulator.

For every state a robot pose is drawn inside the state's cell (uniform over the cell's area
inside the room and clear of the box) with a heading inside its heading sector; box and goal
estimates are seeded near the truth (a well-localised robot); each action is run once per
sample and the next (perceived) state counted. Value iteration on the counted model maximises
the expected discounted success (reward 1 at the sub-task's goal, ``gamma`` close to 1), i.e.
the fewest expected steps to the goal; states or actions never sampled stay where they are.
The states are a coarse view of a continuous world through noisy perception, so a model
sampled from well-localised placements misses how the perceived state really moves along an
episode; the bench therefore refines it with the transitions of episodes run with the current
policy (epsilon-greedy, so every action keeps being tried) and solves again. The final policy
is run in the env like a learner: with the learners' epsilon (the "optimal" line of Figs.
9-11: the best an epsilon-greedy learner could do) and without exploration. Being memoryless
on aliased states, the greedy policy can loop (e.g. keep driving into a wall that its state
does not show); exploration breaks such loops.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import numpy.typing as npt

from controller.task import N_TURN_STATES, Discretiser, Primitive, TaskFrame
from controller.task.discretiser import N_HEADINGS, N_SECTORS, REGION_A_SECTORS, SECTOR_WIDTH
from sim.envs import TaskSim, TaskSimConfig
from sim.scene import SceneConfig, scene
from sim.world import SCENARIOS, Pose

FloatArray = npt.NDArray[np.float64]

PERCEPTION_SIGMA = 0.05
"""Standard deviation (m) of the seeded box and goal estimates of a sample."""

MAX_RANGE = 6.5
"""Farther than any point of the default room from the box (m): bounds the outer ring."""


@dataclass(frozen=True)
class Cell:
    """A position cell: ring (distance band, m) and bearing sector."""

    ring: int
    sector: int
    inner: float
    outer: float


def cells(discretiser: Discretiser, *, turn: bool) -> Iterator[Cell]:
    """The cells a sub-task's states live in: all 36, or region "A"'s two for ``turn``."""
    bounds = (0.0, *discretiser.config.ring_bounds, MAX_RANGE)
    for ring in range(discretiser.n_rings):
        for sector in range(N_SECTORS):
            if turn and not (ring == 0 and sector in REGION_A_SECTORS):
                continue
            yield Cell(ring, sector, bounds[ring], bounds[ring + 1])


def sample_pose(
    sim: TaskSim, frame: TaskFrame, cell: Cell, heading: int, rng: np.random.Generator
) -> Pose | None:
    """A robot pose inside ``cell`` with its task-frame heading in sector ``heading``, inside
    the room and clear of the box; None if 200 draws found no such place."""
    world = sim.config.world
    radius = world.robot_radius
    clearance = radius + world.box_side / math.sqrt(2.0)
    for _ in range(200):
        distance = math.sqrt(rng.uniform(cell.inner**2, cell.outer**2))
        if distance < clearance:
            continue
        bearing = (cell.sector + rng.uniform()) * SECTOR_WIDTH
        x, y = frame.inverse_point(distance * math.cos(bearing), distance * math.sin(bearing))
        if radius <= x <= world.room_width - radius and radius <= y <= world.room_height - radius:
            theta = math.radians(30.0 * heading + rng.uniform(-15.0, 15.0))
            return Pose(x, y, frame.inverse_heading(theta))
    return None


def sample_counts(
    task: str,
    samples: int,
    seed: int,
    states: range | None = None,
    config: TaskSimConfig | None = None,
) -> FloatArray:
    """Transition counts ``N[s, a, s']`` of sub-task ``task`` ("approach" or "turn") from
    ``samples`` placements per state and action (only the full state ids in ``states`` if
    given) in the task of ``config``. The last next-state column counts failures (``turn``
    leaving region "A")."""
    turn = task == "turn"
    sim = TaskSim(config)
    disc = sim.discretiser
    n = N_TURN_STATES if turn else disc.n_states
    counts = np.zeros((n, len(Primitive), n + 1))
    scenario = SCENARIOS["a"]
    frame = TaskFrame.from_points((scenario.box.x, scenario.box.y), scenario.goal)
    rng = np.random.default_rng(seed)
    for cell in cells(disc, turn=turn):
        for heading in range(N_HEADINGS):
            if states is not None and disc.compose(cell.ring, cell.sector, heading) not in states:
                continue
            for action in Primitive:
                for _ in range(samples):
                    pose = sample_pose(sim, frame, cell, heading, rng)
                    if pose is None:
                        break
                    placed = scene(SceneConfig(scenarios=("a",)), int(rng.integers(2**63)), 0)
                    sim.place(dataclasses.replace(placed, robot=pose, box=scenario.box))
                    sim.perceive_truth(rng, PERCEPTION_SIGMA)
                    start = sim.state()
                    sim.run(action)
                    end = sim.state()
                    if turn and not disc.in_region_a(start):
                        continue  # the noisy estimate put the start outside "A"
                    if turn:
                        failed = not disc.in_region_a(end)
                        start, end = disc.turn_index(start), n if failed else disc.turn_index(end)
                    counts[start, action, end] += 1.0
    return counts


def landing_outcomes(task: str, discretiser: Discretiser) -> tuple[FloatArray, FloatArray]:
    """Reward of landing in each next state of ``task`` and whether that terminates; the last
    entry is the failure column of :func:`sample_counts` (no reward, terminal)."""
    if task == "turn":
        n, goals = N_TURN_STATES, discretiser.turn_goal_states()
    else:
        n, goals = discretiser.n_states, discretiser.approach_goal_states()
    reward = np.zeros(n + 1)
    reward[goals] = 1.0
    terminal = reward.copy()
    terminal[n] = 1.0
    return reward, terminal


def transition_probabilities(counts: FloatArray) -> FloatArray:
    """``P[s, a, s']`` from counts; an (s, a) never sampled stays in ``s`` (no progress)."""
    totals = counts.sum(axis=2, keepdims=True)
    probabilities = np.divide(counts, totals, out=np.zeros_like(counts), where=totals > 0)
    for s, a in zip(*np.nonzero(totals[:, :, 0] == 0), strict=True):
        probabilities[s, a, s] = 1.0
    return probabilities


def value_iteration(
    probabilities: FloatArray,
    reward: FloatArray,
    terminal: FloatArray,
    gamma: float = 0.99,
    tolerance: float = 1e-10,
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """Greedy policy and values maximising ``E[sum gamma^t r]`` for ``P[s, a, s']`` (s' may
    include extra terminal columns beyond the states) with the reward and termination of
    landing in ``s'``: the fewest expected steps to the goal, failures avoided."""
    n = probabilities.shape[0]
    values = np.zeros(probabilities.shape[2])
    continuing = gamma * (1.0 - terminal)
    q = probabilities @ (reward + continuing * values)
    for _ in range(100_000):
        values[:n] = q.max(axis=1)
        new_q = probabilities @ (reward + continuing * values)
        if np.max(np.abs(new_q - q)) < tolerance:
            q = new_q
            break
        q = new_q
    return q.argmax(axis=1).astype(np.int64), q.max(axis=1)


class Outcomes(gym.Wrapper[Any, Any, Any, Any]):
    """Keeps each finished episode's success, as the box-push envs report it (``success`` in
    the info of an episode's last step): a sub-task learned is one that ends at its goal, not
    one that ends fast (a failed ``turn`` is a short episode)."""

    def __init__(self, env: gym.Env[Any, Any]) -> None:
        super().__init__(env)
        self.successes: list[bool] = []

    def step(self, action: Any) -> Any:
        observation, reward, terminated, truncated, info = self.env.step(action)
        if terminated or truncated:
            self.successes.append(bool(info.get("success", False)))
        return observation, reward, terminated, truncated, info


def run_policy(
    env: gym.Env,
    policy: npt.NDArray[np.int64],
    episodes: int,
    seed: int,
    *,
    epsilon: float = 0.0,
    counts: FloatArray | None = None,
) -> list[int]:
    """Steps per episode of ``policy`` in ``env``, epsilon-greedy with ``epsilon`` (resets
    seeded ``seed``, ``seed + 1``...). With ``counts`` (``N[s, a, s']`` with a last failure
    column) every transition seen is added to it: experience of the real perceived dynamics."""
    rng = np.random.default_rng(seed)
    failure = None if counts is None else counts.shape[2] - 1
    steps: list[int] = []
    for episode in range(episodes):
        s, _ = env.reset(seed=seed + episode)
        count, done = 0, False
        while not done:
            a = int(rng.integers(len(Primitive))) if rng.random() < epsilon else int(policy[s])
            s_next, reward, terminated, truncated, info = env.step(a)
            if counts is not None and failure is not None:
                failed = terminated and not info.get("success", False)
                counts[s, a, failure if failed else int(s_next)] += 1.0
            s, count, done = s_next, count + 1, terminated or truncated
        steps.append(count)
    return steps


def make_env(task: str, config: TaskSimConfig | None = None) -> Outcomes:
    """The registered env of ``task`` ("approach_a", "approach_b" or "turn") on the task of
    ``config``, keeping its episodes' successes (:class:`Outcomes`)."""
    if task == "turn":
        return Outcomes(gym.make("sspql/BoxPushTurn-v0", config=config))
    if task not in ("approach_a", "approach_b"):
        raise ValueError(f"task must be approach_a, approach_b or turn, got {task!r}")
    return Outcomes(gym.make("sspql/BoxPushApproach-v0", initial_config=task[-1], config=config))
