"""``sspql controller``: perception, task, learners and motion primitives as one Zenoh node.

It subscribes to odometry, sonar and camera blobs (and, against a simulator, the ground truth),
runs :class:`~controller.task.BoxPushTask` once per odometry tick and publishes ``cmd_vel``
and its :class:`~interfaces.messages.ControllerState`.

- **lockstep**: a tick is computed when the simulator's :class:`~interfaces.messages.SimFrame`
  of that tick arrives (its odometry, sonar, blobs and truth in one sample); a tick the base
  publishes again (it resends while waiting) gets the same answer again, never a second task
  tick, so a run is a function of its seeds. Each command tells the simulator whether the
  next tick's frame needs a sonar scan (:attr:`~interfaces.messages.CmdVel.scan_next`: what
  :attr:`~controller.task.BoxPushTask.needs_sonar` says once the tick is done, as the
  in-process runner asks it before the next), so the simulator ray-casts only the scans the
  task reads. (A sonar geometry that arrives in the middle of an episode may make the task
  want a scan at a tick the simulator was told to skip: that tick's guard then sees none.)
- **realtime**: every odometry sample is a tick, with the latest sonar and any new blobs.

Safety: the controller pauses (zero velocity, no learning) while odometry or sonar is older
than ``stale_s``, a configured driver's liveliness token is absent or that driver reports an
active :class:`~interfaces.messages.Fault`, and resumes when all is well again (a fault is
over when its driver clears it or its process is gone). The episode running at that moment is
recorded as interrupted, not as a result.

Drives stop early when the sonars see something too close in their direction
(:class:`~controller.task.SonarGuard`, configured by ``guard``), over the sonar ring's geometry
asked from its queryable (the simulated base or the sonar driver) once the session is open;
when no answer comes within ``geometry_timeout_s`` the controller starts without the guard,
logs a warning and keeps asking every :data:`GEOMETRY_ASK_S`: a sonar driver that comes up
late guards the drives from its first answer on.

Learning is in memory, or durable with a state directory (the wiring's ``state``): both
learners are restored before the node reports ready, every transition is journaled before the
next action, and the episode numbering goes on from the last run (:mod:`controller.learners`).

Episodes against a simulator (the wiring's ``sim``): the controller asks the simulator's
``sim/reset`` queryable to start each episode; an episode ends when the truth says the box is
in the goal (success), when the task believes it is done (success only if the truth agrees)
or after ``max_episode_ticks``. Without a simulator an episode ends when the task is done.
Every episode is appended as a JSON line to ``episodes_file`` when one is given.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Protocol

import msgspec

from controller import outcomes
from controller.answer_first import answer_first
from controller.config import ControllerConfig, Wiring, sensor_subscriptions
from controller.fleet.member import FleetMember, NoFleet, join_fleet
from controller.learners import TaskLearners, agent_specs, open_learners
from controller.results import ControllerResult, EpisodeCounts, EpisodeRecord
from controller.task import (
    BoxPushTask,
    Discretiser,
    EpisodeEnd,
    Perception,
    PrimitiveExecutor,
    PushRule,
    SearchRule,
    SonarGuard,
    Subtask,
    Transition,
)
from interfaces.keys import Keys
from interfaces.messages import (
    BlobList,
    CmdVel,
    ControllerState,
    EpisodeRequest,
    EpisodeStart,
    Fault,
    Message,
    Odometry,
    SimFrame,
    SimTruth,
    SonarGeometry,
    SonarScan,
)
from interfaces.session import ZenohConfig
from runtime.node import (
    Event,
    Freshness,
    Node,
    NodeHooks,
    Presence,
    Received,
    Timings,
    open_node,
    serve,
)

CHECK_PERIOD_S = 0.02
"""How often staleness and liveliness are looked at (well under any staleness limit)."""

GEOMETRY_RETRY_S = 0.1
"""Pause between two asks for the sonar geometry while no queryable answers yet."""

GEOMETRY_ASK_S = 1.0
"""Period of the asks for the sonar geometry after start-up, while drives are unguarded."""

class TaskObserver(Protocol):
    """What a recorder (e.g. ``controller.recorder.TaskRecording``) gets from the task."""

    def on_step(self, transition: Transition) -> None: ...

    def on_episode(self, end: EpisodeEnd) -> None: ...

    def tick(self, odom: Odometry, blobs: BlobList | None, sonar: SonarScan | None,
             command: CmdVel | None = None) -> None: ...

    def on_geometry(self, geometry: SonarGeometry) -> None: ...

    def on_result(self, record: EpisodeRecord) -> None: ...


def make_task(
    config: ControllerConfig, learners: TaskLearners, geometry: SonarGeometry | None
) -> BoxPushTask:
    """The task of ``config`` learning with ``learners``; its drives guarded by the sonars of
    ``geometry`` (None: unguarded)."""
    guard = SonarGuard(geometry, config.guard) if geometry is not None else None
    executor = PrimitiveExecutor(config.primitives, guard=guard)
    return BoxPushTask(
        learners.approach,
        learners.turn,
        config=config.task,
        perception=Perception(config.perception, Discretiser(config.discretiser)),
        executor=executor,
        search=SearchRule(executor, config.search),
        push=PushRule(executor, config.push),
    )


class Controller:
    """The controller's logic between the node's inbox and the task; no loop, no sleeping.

    ``phase``: "idle" (no episode; one is started when not paused), "starting" (waiting for
    the simulator's reply), "running", "finished" (every episode asked for is done).
    """

    def __init__(
        self,
        config: ControllerConfig,
        wiring: Wiring,
        node: Node,
        task: BoxPushTask,
        learners: TaskLearners,
        observer: TaskObserver | None = None,
        *,
        fleet: FleetMember | NoFleet | None = None,
    ) -> None:
        self.config = config
        self.wiring = wiring
        self.node = node
        self.keys = node.keys
        self.task = task
        self.learners = learners
        self.observer = observer
        self.fleet = fleet
        """The fleet membership whose shared transitions :meth:`work` absorbs (None: alone)."""
        self.lockstep = wiring.mode == "lockstep"
        task.on_step = self._on_step
        task.on_episode = self._on_episode
        self._ticking: Odometry | None = None
        """Real time: the sample being ticked, until it is answered."""
        if not self.lockstep:  # a sample's command never waits for the learning step
            answer_first(task.agents, self._answer_first)
        watched = {self.keys.odom: config.stale_s, self.keys.sonar_ranges: config.stale_s}
        self.freshness = Freshness(watched)
        self.trigger = self.keys.sim_frame if self.lockstep else self.keys.odom
        """The key whose samples start a tick."""
        self.latest: dict[str, Message] = {}
        self.present: set[str] = set()
        self.faults: dict[str, str] = {}
        """Active faults of the configured drivers: driver name -> its message."""
        self.phase = "idle"
        self.paused, self.reason = True, "waiting for drivers and sensor data"
        task.pause(self.reason)
        self.episode: EpisodeCounts | None = None
        self.next_episode = learners.next_episode
        self.end_reason = "start"
        self.reset_due = math.inf
        self.records: list[EpisodeRecord] = []
        self.completed = 0
        self.answered_tick = -1
        self.last_command: CmdVel | None = None
        self.used_blobs: BlobList | None = None
        self.learning_steps = 0
        self._published_state: tuple[object, ...] | None = None
        self.ticks = 0
        self._tick_started = 0.0
        self._check_due = -math.inf
        self._geometry_due = -math.inf
        self.compute = Timings()
        self._episodes_file = Path(config.episodes_file) if config.episodes_file else None

    # -- events --
    def handle(self, event: Event, now: float) -> None:
        """Act on one validated event of the node's inbox."""
        if isinstance(event, Presence):
            if event.alive:
                self.present.add(event.node)
            else:
                self.present.discard(event.node)
                self.faults.pop(event.node, None)  # its successor reports its own faults
            self.node.log.info("node %s %s", event.node, "up" if event.alive else "lost")
            self.check(now, force=True)
            return
        assert isinstance(event, Received)
        message = event.message
        if isinstance(message, EpisodeStart):
            self._started(message, now)
            return
        if isinstance(message, Fault):
            self._fault(message, now)
            return
        if isinstance(message, SonarGeometry):
            self._guard_with(message)
            return
        for key, sample in self._samples(event.key, message):
            self.freshness.seen(key, now)
            if sample is None:  # a frame scanned only on demand: no scan this tick
                self.latest.pop(key, None)
            else:
                self.latest[key] = sample
        if self.paused:
            self.check(now, force=True)  # fresh data may lift the pause before this tick
        odom = self.latest.get(self.keys.odom)
        if isinstance(odom, Odometry) and event.key == self.trigger:
            self._on_tick(odom, now)

    def _samples(self, key: str, message: Message) -> tuple[tuple[str, Message | None], ...]:
        """The sensor samples ``message`` on ``key`` holds, each with its interface's key (a
        frame's sonar None: the simulator, alive, skipped a scan nobody asked for)."""
        if not isinstance(message, SimFrame):
            return ((key, message),)
        return (
            (self.keys.odom, message.odom),
            (self.keys.sonar_ranges, message.sonar),
            (self.keys.camera_blobs, message.blobs),
            (self.keys.sim_truth, message.truth),
        )

    def check(self, now: float, *, force: bool = False) -> None:
        """Pause or resume on staleness and liveliness; start or retry an episode.

        Looked at every :data:`CHECK_PERIOD_S` at most unless ``force`` (cheap on the tick path).
        """
        if not force and now < self._check_due:
            return
        self._check_due = now + CHECK_PERIOD_S
        self._ask_geometry(now)
        reason = self._pause_reason(now)
        if reason and not self.paused:
            self._pause(reason, now)
        elif not reason and self.paused:
            self._resume()
        elif reason != self.reason:
            self.reason = reason
            self._publish_state(None)
        if self.paused or self.phase == "finished":
            return
        if self.phase == "idle" or (self.phase == "starting" and now >= self.reset_due):
            self._start_next(now)

    def _ask_geometry(self, now: float) -> None:
        """While the drives are unguarded, ask for the sonar ring's geometry (its driver may
        have come up after the controller) every :data:`GEOMETRY_ASK_S`."""
        if self.task.executor.guard is not None or now < self._geometry_due:
            return
        self._geometry_due = now + GEOMETRY_ASK_S
        self.node.ask(self.keys.sonar_geometry, None, SonarGeometry, GEOMETRY_ASK_S)

    def _guard_with(self, geometry: SonarGeometry) -> None:
        """Guard the drives with the sonars of ``geometry`` (the first answer only)."""
        if self.task.executor.guard is None:
            self.task.executor.guard = SonarGuard(geometry, self.config.guard)
            if self.observer is not None:
                self.observer.on_geometry(geometry)
            self.node.log.info(
                "sonar guard on, over a ring of %d sonars (its geometry came after start-up)",
                len(geometry.angles),
            )

    def _fault(self, fault: Fault, now: float) -> None:
        """A driver's fault report: an active fault of a configured driver pauses, its
        clearing lifts that pause (faults of nodes this controller does not wait for are
        logged only)."""
        if fault.source not in self.wiring.drivers:
            self.node.log.info(
                "fault of %s (not a driver of this controller): %s", fault.source, fault.message
            )
            return
        if fault.active:
            self.node.log.warning("fault of %s: %s", fault.source, fault.message)
            self.faults[fault.source] = fault.message
        elif self.faults.pop(fault.source, None) is not None:
            self.node.log.info("fault of %s cleared: %s", fault.source, fault.message)
        self.check(now, force=True)

    def _pause_reason(self, now: float) -> str:
        parts = []
        missing = [name for name in self.wiring.drivers if name not in self.present]
        if missing:
            parts.append(f"driver {', '.join(missing)} not alive")
        parts += [f"fault of {name}: {text}" for name, text in sorted(self.faults.items())]
        stale = self.freshness.stale(now)
        if stale:
            names = ", ".join(key.removeprefix(f"{self.keys.root}/") for key in stale)
            parts.append(f"no fresh {names} within {self.config.stale_s:g} s")
        return "; ".join(parts)

    # -- pause and resume --
    def _pause(self, reason: str, now: float) -> None:
        self.node.log.warning("paused: %s", reason)
        self.paused, self.reason = True, reason
        self.task.pause(reason)
        if self.phase == "running":
            self._finish(outcomes.INTERRUPTED, False, now)
        elif self.phase == "starting":
            self.phase = "idle"
        self._stop_motors()
        self._publish_state(None)

    def _resume(self) -> None:
        self.node.log.info("commanding (was: %s)", self.reason)
        self.paused, self.reason = False, ""
        self.task.resume()
        self._publish_state(None)

    # -- episodes --
    def _start_next(self, now: float) -> None:
        number = self.next_episode
        if not self.wiring.sim:
            self._begin(number, "", self.answered_tick + 1, now)
            return
        self.node.ask(
            self.keys.sim_reset,
            EpisodeRequest(episode=number, reason=self.end_reason),
            EpisodeStart,
            self.config.reset_timeout_s,
        )
        self.phase = "starting"
        self.reset_due = now + self.config.reset_timeout_s

    def _started(self, start: EpisodeStart, now: float) -> None:
        if self.phase != "starting" or start.episode != self.next_episode:
            return  # the answer to a request given up on
        self._begin(start.episode, start.scenario, start.tick, now)

    def _begin(self, number: int, scenario: str, first_tick: int, now: float) -> None:
        self.node.log.info("episode %d started (scenario %r)", number, scenario)
        self.episode = EpisodeCounts(number, scenario, now)
        self.next_episode = number + 1
        self.learners.episode_started(number)
        self.answered_tick = first_tick - 1
        self.last_command = None
        self.phase = "running"

    def _finish(self, outcome: str, success: bool, now: float) -> None:
        counts = self.episode
        assert counts is not None
        self.task.reset()  # ends a running sub-task (a push it cuts counts "cut") and searches
        outcomes.settle_pushes(counts.pushes, success=success)
        record = counts.record(outcome, success, now)
        self.episode = None
        self.end_reason = outcome
        self.records.append(record)
        if self.observer is not None:
            self.observer.on_result(record)
        if outcome != outcomes.INTERRUPTED:
            self.completed += 1
        self.node.log.info(
            "episode %d: %s%s, steps %s, ticks %s",
            record.episode,
            outcome,
            " (box in goal)" if success else "",
            record.steps,
            sum(record.ticks.values()),
        )
        if self._episodes_file is not None:
            with self._episodes_file.open("ab") as out:
                out.write(msgspec.json.encode(record) + b"\n")
        done = self.config.episodes and self.completed >= self.config.episodes
        self.phase = "finished" if done else "idle"

    # -- ticks --
    def _on_tick(self, odom: Odometry, now: float) -> None:
        if self.lockstep and odom.tick <= self.answered_tick:
            repeated = odom.tick == self.answered_tick
            if repeated and self.last_command is not None:  # the base asks again: same answer
                self.node.publish(self.keys.cmd_vel, self.last_command)
            return
        if self.paused or self.phase != "running":
            if not self.lockstep:  # in lockstep, not answering freezes the world
                self._command(_zero(odom))
            return
        assert self.episode is not None
        truth = self.latest.get(self.keys.sim_truth) if self.wiring.sim else None
        in_goal = isinstance(truth, SimTruth) and truth.box_in_goal
        if in_goal:
            self._end_at(odom, outcomes.GOAL, True, now)
            return
        if self.config.max_episode_ticks and self.episode.ticks.total() >= (
            self.config.max_episode_ticks
        ):
            self._end_at(odom, outcomes.LIMIT, False, now)
            return
        blobs = self.latest.get(self.keys.camera_blobs)
        fresh_blobs = None
        if isinstance(blobs, BlobList) and blobs is not self.used_blobs:
            fresh_blobs = self.used_blobs = blobs  # a camera frame is fused once
        sonar = self.latest.get(self.keys.sonar_ranges)
        scan = sonar if isinstance(sonar, SonarScan) else None
        subtask = str(self.task.subtask)
        self._ticking, self._tick_started = odom, now
        try:
            command = self.task.tick(odom, fresh_blobs, scan)
        finally:
            self._ticking = None
        self.episode.ticks[subtask] += 1
        self.ticks += 1
        done = self.task.done
        answer = None
        if not done:  # answer first: the observer (recording) then overlaps the base's step
            answer = msgspec.structs.replace(command, tick=odom.tick, stamp=odom.stamp)
            if self.lockstep:  # the task knows now whether it reads the next tick's sonars
                answer = msgspec.structs.replace(answer, scan_next=self.task.needs_sonar)
            first = self.answered_tick != odom.tick  # not answered ahead of a learning step
            self._command(answer)
            if first:
                self.compute.add(time.monotonic() - now)
        if self.observer is not None:
            self.observer.tick(odom, fresh_blobs, scan, answer)
        if done:
            self._end_at(odom, outcomes.BELIEVED, in_goal or not self.wiring.sim, now)
            return
        self._publish_state(odom)

    def _end_at(self, odom: Odometry, outcome: str, success: bool, now: float) -> None:
        """End the episode at this tick: the tick is not answered in lockstep (the reset
        follows), a zero command is sent in real time."""
        self._finish(outcome, success, now)
        if not self.lockstep:
            self._command(_zero(odom))
        self._publish_state(odom)

    def _answer_first(self) -> None:
        """Real time, called ahead of every learning call: answer the sample being ticked now
        (once) with zero velocity, the command of the primitive that has just ended, so the
        learning step runs after its sample's command is sent (:mod:`controller.answer_first`)."""
        odom = self._ticking
        if odom is not None:
            self._ticking = None
            self._command(_zero(odom))
            self.compute.add(time.monotonic() - self._tick_started)

    def _command(self, command: CmdVel) -> None:
        self.node.publish(self.keys.cmd_vel, command)
        self.answered_tick = command.tick
        self.last_command = command

    def _stop_motors(self) -> None:
        """Send zero velocity now (pause and exit)."""
        odom = self.latest.get(self.keys.odom)
        tick = odom.tick if isinstance(odom, Odometry) else 0
        self.node.publish(self.keys.cmd_vel, CmdVel(linear=0.0, angular=0.0, tick=tick))

    def _publish_state(self, odom: Odometry | None) -> None:
        """Publish the ControllerState when what it says changed (not every tick: the
        sub-task, state and action change once per learning step)."""
        if odom is None:
            latest = self.latest.get(self.keys.odom)
            odom = latest if isinstance(latest, Odometry) else None
        episode = self.episode.number if self.episode else self.next_episode
        summary = (
            str(self.task.subtask),
            self.task.state,
            self.task.action,
            episode,
            self.learning_steps,
            self.paused,
            self.reason,
        )
        if summary == self._published_state:
            return
        self._published_state = summary
        self.node.publish(
            self.keys.controller_state,
            ControllerState(
                subtask=summary[0],
                state=self.task.state,
                action=self.task.action,
                episode=episode,
                step=self.learning_steps,
                paused=self.paused,
                reason=self.reason,
                stamp=odom.stamp if odom else 0.0,
                tick=odom.tick if odom else 0,
            ),
        )

    # -- task callbacks --
    def _on_step(self, transition: Transition) -> None:
        self.learning_steps += 1
        if self.episode is not None:
            self.episode.steps[str(transition.subtask)] += 1
        if self.observer is not None:
            self.observer.on_step(transition)

    def _on_episode(self, end: EpisodeEnd) -> None:
        if self.episode is not None and end.subtask is Subtask.PUSH:
            self.episode.pushes.append(
                outcomes.push_outcome(end.outcome, refused=self.task.push.refused)
            )
        if self.observer is not None:
            self.observer.on_episode(end)

    @property
    def state(self) -> str:
        """A one-line state for the node's status."""
        if self.paused:
            return f"paused: {self.reason}"
        episode = self.episode.number if self.episode else self.next_episode
        return f"{self.phase} episode {episode} {self.task.subtask}"

    @property
    def finished(self) -> bool:
        """Every episode asked for is done."""
        return self.phase == "finished"

    def work(self, now: float) -> float:
        """The periodic checks (:meth:`check`) and the fleet's shared transitions taken in
        (:meth:`controller.fleet.FleetMember.pump`); then events are awaited as long as the
        loop allows."""
        self.check(now)
        if self.fleet is not None:
            self.fleet.pump(now)
        return math.inf

    def close(self, now: float) -> None:
        """Exit path: motors stopped first, then the state says so."""
        self._stop_motors()
        self.paused, self.reason = True, "shutdown"
        self._publish_state(None)


def _zero(odom: Odometry) -> CmdVel:
    return CmdVel(linear=0.0, angular=0.0, tick=odom.tick, stamp=odom.stamp)


def fetch_sonar_geometry(node: Node, timeout_s: float) -> SonarGeometry | None:
    """The sonar ring's geometry from its queryable, asked again every
    :data:`GEOMETRY_RETRY_S` until a valid answer comes, ``timeout_s`` (s) pass or the node is
    stopped (None then: a warning is logged). For start-up, before the node subscribes to
    anything: its inbox holds only the replies (validated there, a bad one counted and logged
    as a drop) and the wake-up of a stop."""
    deadline = time.monotonic() + timeout_s
    key = node.keys.sonar_geometry
    ask_due = -math.inf
    while not node.stopping and (now := time.monotonic()) < deadline:
        if now >= ask_due:
            node.ask(key, None, SonarGeometry, deadline - now)
            ask_due = now + GEOMETRY_RETRY_S
        event = node.next_event(min(ask_due, deadline) - now)
        if isinstance(event, Received) and isinstance(event.message, SonarGeometry):
            node.log.info("sonar guard over a ring of %d sonars", len(event.message.angles))
            return event.message
    node.log.warning(
        "no sonar geometry on %s within %g s: drives run without the sonar guard until it "
        "answers",
        key,
        timeout_s,
    )
    return None


def run_controller(
    config: ControllerConfig,
    wiring: Wiring,
    zenoh: ZenohConfig,
    *,
    hooks: NodeHooks | None = None,
    observer: Callable[[BoxPushTask], TaskObserver] | None = None,
    stop: threading.Event | None = None,
) -> ControllerResult:
    """Run the controller until its episodes are done, SIGINT/SIGTERM, or ``stop``.

    The learners are restored (``wiring.state``) and the sonar geometry asked for
    (:func:`fetch_sonar_geometry`) first, so ``hooks.ready`` means "restored, guarded, declared
    and listening" (:func:`runtime.node.serve` runs the loop);
    ``observer`` builds a recorder for the task (called once the task exists). On the way out
    the motors are stopped, the session closed, then the durable learners snapshotted.
    """
    keys = Keys(wiring.robot)
    started = time.monotonic()
    with (
        open_learners(agent_specs(config), wiring.state) as learners,
        open_node(zenoh, keys, config.name, stop=stop) as node,
        join_fleet(wiring.fleet, wiring.robot, node.session, learners,
                   wiring.state.dir if wiring.state else None) as fleet,
    ):
        node.log.info("%s", learners.describe())
        learners = fleet.learners  # sharing what they journal when in a fleet
        geometry = fetch_sonar_geometry(node, config.geometry_timeout_s)
        task = make_task(config, learners, geometry)
        controller = Controller(config, wiring, node, task, learners,
                                observer(task) if observer else None, fleet=fleet)
        if geometry is not None and controller.observer is not None:
            controller.observer.on_geometry(geometry)
        for key, kind in sensor_subscriptions(wiring, keys):
            node.subscribe(key, kind)
        node.subscribe(keys.faults, Fault)
        node.watch_liveliness()
        cpu = time.process_time()
        serve(node, controller, hooks)
        return ControllerResult(
            episodes=controller.records,
            dropped=node.drops.snapshot(),
            ticks=controller.ticks,
            wall_s=time.monotonic() - started,
            tick_compute_s=controller.compute.values(),
            cpu_s=time.process_time() - cpu,
        )
