"""The default Rerun layout of a run: map, task view, learned model, plots and log.

Rerun's 2D views draw +y downwards (image convention) and cannot be flipped, so the map and
the task view are 3D views looked at from above with +z up: the data keep the project's
frame (x right, y up, theta counter-clockwise) and the view shows it the right way round.

The entity tree it lays out (what the recorders in ``sim.recording`` and
``controller.recording`` log):

- ``world/truth/...`` (simulator): walls, goal, box, robot; ``world/odometry``,
  ``world/estimate/...``, ``world/sonar``, ``world/camera/...`` (controller).
- ``task/...``: the task frame, the 36 cells and region "A", the current cell, the robot in
  the task frame, the sub-task and the discrete state.
- ``learning/...``: transitions, Q and Vssp of the current state, the planned stochastic
  shortest path, the learned transition graph, the Q tables, steps per episode.
"""

from __future__ import annotations

import rerun.blueprint as rrb

from interfaces.recording import SIM_TIME

ROOM_CENTRE = (2.5, 2.0)
"""Centre (m) of the default 5 m x 4 m room: where the map's eye looks down at first."""


def _top_down(x: float, y: float, height: float) -> rrb.EyeControls3D:
    """An eye ``height`` metres above (x, y), looking straight down, +y up on screen."""
    return rrb.EyeControls3D(
        position=(x, y, height), look_target=(x, y, 0.0), eye_up=(0.0, 1.0, 0.0)
    )


def default_blueprint() -> rrb.Blueprint:
    """Map and log | task view and learned graph | steps, values and state plots."""
    world = rrb.Spatial3DView(
        name="Map (world frame)",
        origin="world",
        eye_controls=_top_down(*ROOM_CENTRE, 8.0),
    )
    task = rrb.Spatial3DView(
        name="Task frame: cells, state, plan",
        origin="/",
        contents=["+ task/**", "+ learning/plan/**", "- task/state", "- task/subtask"],
        eye_controls=_top_down(0.0, 0.0, 5.0),
    )
    graph = rrb.GraphView(name="Learned transitions", origin="learning/graph")
    steps = rrb.TimeSeriesView(
        name="Steps per episode",
        origin="/",
        contents=["+ learning/steps/**", "+ learning/episode_steps"],
    )
    values = rrb.TimeSeriesView(
        name="Q and Vssp of the current state",
        origin="/",
        contents=["+ learning/q", "+ learning/vssp", "+ learning/plan/value"],
    )
    state = rrb.TimeSeriesView(name="Discrete state", origin="task/state")
    text = rrb.TextLogView(
        name="Log",
        origin="/",
        contents=["+ learning/transition", "+ learning/episodes", "+ task/subtask"],
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(world, text, row_shares=[3, 1]),
            rrb.Vertical(task, graph, row_shares=[3, 2]),
            rrb.Vertical(steps, values, state),
            column_shares=[3, 3, 2],
        ),
        rrb.TimePanel(timeline=SIM_TIME),
    )
