"""Reading a recording back: what an ``.rrd`` file holds per entity, and a timeline's values."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any


@dataclass(frozen=True, slots=True)
class EntityInfo:
    """What a recording holds for one entity: temporal rows, whether it has static data, and
    the timelines its temporal rows are on."""

    rows: int
    static: bool
    timelines: frozenset[str]


def summarise(path: str | Path) -> dict[str, EntityInfo]:
    """Every entity of the (first) recording in an ``.rrd`` file, by path (``/world/...``)."""
    from rerun.chunk import RrdReader

    rows: dict[str, int] = {}
    static: dict[str, bool] = {}
    timelines: dict[str, set[str]] = {}
    for chunk in RrdReader(str(path)).stream():
        entity = chunk.entity_path
        rows.setdefault(entity, 0)
        static.setdefault(entity, False)
        timelines.setdefault(entity, set())
        if chunk.is_static:
            static[entity] = True
        else:
            rows[entity] += chunk.num_rows
            timelines[entity].update(chunk.timeline_names)
    return {e: EntityInfo(rows[e], static[e], frozenset(timelines[e])) for e in sorted(rows)}


def timeline_values(path: str | Path, entity: str, timeline: str) -> list[Any]:
    """The ``timeline`` value of every temporal row of ``entity`` (sequences as ints, times
    as ``timedelta``), in file order."""
    from rerun.chunk import RrdReader

    values: list[Any] = []
    for chunk in RrdReader(str(path)).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            values += chunk.to_record_batch().column(timeline).to_pylist()
    return values
