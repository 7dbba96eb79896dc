"""The default Rerun layout of a run: map, task view, learning curve, learned graph and plan.

On top the map, the task frame (cells, state, the current plan) and the learning curve (steps
of every sub-task episode over the whole run, whatever the playhead); below the learned
transition graph with the current plan on it, the current state's values (tabs) and the
log. Plots that are about the current state follow the playhead over a window of
``RECENT_S`` seconds; legends sit in the corner their data leave free, or are replaced by the
series' colours in the title. The side panels start collapsed so the views get the room.

Rerun's 2D views draw +y downwards (image convention) and cannot be flipped, so the map and
the task view are 3D views looked at from above with +z up: the data keep the project's
frame (x right, y up, theta counter-clockwise) and the view shows it the right way round.

The entity tree it lays out (what the recorders in ``sim.recorder`` and
``controller.recorder`` log):

- ``world/truth/...`` (simulator): walls, goal, box, robot; ``world/odometry``,
  ``world/estimate/...``, ``world/sonar``, ``world/camera/...`` (controller).
- ``task/...``: the task frame, the 36 cells and region "A", the current cell, the robot in
  the task frame, the sub-task and the discrete state.
- ``learning/...``: transitions, Q and Vssp of the current state, the planned stochastic
  shortest path, the learned transition graph (``learning/graph/<subtask>``, with the plan in
  ``learning/graph/plan``; laid out by ``controller.recorder.graph_positions``), the Q tables,
  steps per episode.
"""

from __future__ import annotations

import rerun.blueprint as rrb
from rerun.encodings import TimeRangeBoundary

from runtime.recording.names import EPISODE, SIM_TIME, STEP

TIMELINES = (SIM_TIME, STEP, EPISODE)
"""Every timeline a recording has."""

RECENT_S = 120.0
"""Simulated seconds before the playhead shown by the plots of the current state."""

RECENT_STEPS = 100
"""Learning steps before the playhead shown by those plots on the ``step`` timeline."""

ROOM_CENTRE = (2.5, 2.0)
"""Centre (m) of the default 5 m x 4 m room: where the map's eye looks down at first."""


def _top_down(x: float, y: float, height: float) -> rrb.EyeControls3D:
    """An eye ``height`` metres above (x, y), looking straight down, +y up on screen."""
    return rrb.EyeControls3D(
        position=(x, y, height), look_target=(x, y, 0.0), eye_up=(0.0, 1.0, 0.0)
    )


def whole_run() -> list[rrb.VisibleTimeRange]:
    """Every timeline's whole range: a plot of the whole run, not a window at the playhead."""
    return [
        rrb.VisibleTimeRange(timeline, start=TimeRangeBoundary.infinite(),
                             end=TimeRangeBoundary.infinite())
        for timeline in TIMELINES
    ]


def recent() -> list[rrb.VisibleTimeRange]:
    """The last ``RECENT_S`` simulated seconds (or as many steps) up to the playhead."""
    return [
        rrb.VisibleTimeRange(SIM_TIME, start=TimeRangeBoundary.cursor_relative(seconds=-RECENT_S),
                             end=TimeRangeBoundary.cursor_relative()),
        rrb.VisibleTimeRange(STEP, start=TimeRangeBoundary.cursor_relative(seq=-RECENT_STEPS),
                             end=TimeRangeBoundary.cursor_relative()),
    ]


def _current(name: str, contents: list[str]) -> rrb.TimeSeriesView:
    """A plot of the current state's values over the recent window, legend at the left
    (the newest data are at the right, at the playhead)."""
    return rrb.TimeSeriesView(
        name=name, origin="/", contents=contents, time_ranges=recent(),
        plot_legend=rrb.PlotLegend(corner=rrb.Corner2D.LeftTop),
    )


def default_blueprint() -> rrb.Blueprint:
    """Map, task view and learning curve | learned graph, current values and log."""
    world = rrb.Spatial3DView(
        name="Map (world frame)",
        origin="world",
        eye_controls=_top_down(*ROOM_CENTRE, 8.0),
    )
    task = rrb.Spatial3DView(
        name="Task frame: cells, state, plan",
        origin="/",
        contents=["+ task/**", "+ learning/plan", "- task/state", "- task/subtask"],
        eye_controls=_top_down(0.0, 0.0, 5.0),
    )
    curve = rrb.TimeSeriesView(
        name="Learning curve: steps per sub-task episode (approach blue, turn orange)",
        origin="learning/steps",
        time_ranges=whole_run(),
        axis_x=rrb.TimeAxis(view_range=rrb.TimeRange(start=TimeRangeBoundary.infinite(),
                                                     end=TimeRangeBoundary.infinite())),
        plot_legend=rrb.PlotLegend(visible=False),
    )
    graph = rrb.Spatial2DView(
        name="Learned transitions (column: bearing, row: distance, clock: heading, green: "
        "region A; approach grey, turn orange; plan blue from the state now, red)",
        origin="learning/graph",
    )
    values = rrb.Tabs(
        _current("Q(s,·)", ["+ learning/q"]),
        _current("Vssp(s,·)", ["+ learning/vssp", "+ learning/plan/value"]),
        _current("steps so far", ["+ learning/episode_steps"]),
        _current("state id", ["+ task/state"]),
    )
    text = rrb.TextLogView(
        name="Log",
        origin="/",
        contents=["+ learning/transition", "+ learning/episodes", "+ task/subtask"],
    )
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(world, task, curve, column_shares=[1, 1, 1]),
            rrb.Horizontal(graph, values, text, column_shares=[6, 3, 3]),
            row_shares=[11, 9],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(timeline=SIM_TIME, state="collapsed"),
    )
