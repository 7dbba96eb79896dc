"""``sspql sim-base``: the loopback simulated base, a driver node backed by the world model.

It provides the base, sonar and camera interfaces from :class:`~sim.world.World`,
:class:`~sim.sensors.SonarRing` and :class:`~sim.sensors.Camera`: each tick it publishes
sonar, blobs, the ground truth and odometry, all stamped with the tick (they may arrive in
any order), and the simulated clock, and it takes ``cmd_vel``. Two time modes:

- **lockstep**: the world steps tick ``k`` only when the ``cmd_vel`` stamped ``k`` arrives,
  so a run is a function of its seed, as fast as both processes allow. The tick's samples go
  out first together as one :class:`~interfaces.messages.SimFrame`, what a lockstep
  controller answers (one sample, one hand-over on the critical path), then on their own
  keys. The sonar ring is scanned on demand: only when the command that stepped to the tick
  asked for it (:attr:`~interfaces.messages.CmdVel.scan_next`, what the task will read), and
  at every episode's first tick; a frame without a scan carries ``sonar=None`` (the scan is
  most of the base's work per tick, and its noise depends only on the seed and the tick, so
  skipping one changes no other reading). While it waits, the tick is re-published every
  ``resend_s`` (a late controller, or a sample lost before the route existed, is caught up
  this way). Time is frozen meanwhile: nothing moves.
- **realtime**: the world steps every ``dt`` of wall time with the latest command.

Safety holds in both (:class:`~drivers.safety.Deadman`): speeds are clamped; no command
for ``deadman_s``, an e-stop or shutdown gives zero velocity (in lockstep the odometry then
reports the base at rest while it waits). Episodes: the ``sim/reset`` queryable takes an
:class:`~interfaces.messages.EpisodeRequest`, reports the truth of the episode just ended and
resets the world to the next scenario; each episode's noise is seeded from ``(seed, episode)``
so it does not depend on what came before.
"""

from __future__ import annotations

import argparse
import math
import threading
import time
from collections.abc import Sequence
from typing import Literal, Protocol

import msgspec

from drivers.safety import Deadman
from interfaces.keys import Keys
from interfaces.messages import (
    CmdVel,
    EpisodeRequest,
    EpisodeStart,
    EStop,
    Odometry,
    SimClock,
    SimFrame,
)
from interfaces.session import ZenohConfig
from runtime.node import (
    Event,
    Node,
    NodeHooks,
    Received,
    Request,
    Timings,
    configure_logging,
    open_node,
    serve,
    supervised,
    write_result,
)
from runtime.options import refuse, writable_parent
from runtime.recording.flags import add_arguments as add_recording_arguments
from runtime.recording.flags import from_arguments as open_recording
from runtime.setup import NodeSetup, add_node_arguments, given, session_and_level
from sim.recorder import sim_recorder
from sim.scene import RunClock, SceneConfig, reset_world, scene
from sim.sensors import Camera, CameraConfig, SonarConfig, SonarRing, default_sonar_geometry
from sim.world import Pose, World, WorldConfig

SENT_KEPT = 100
"""Real time: ticks whose send time is kept to time their answers (5 s at 20 Hz)."""


class SimBaseConfig(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """The simulated base node. Times in seconds, speeds in m/s and rad/s.

    ``scene``: where each episode starts (:mod:`sim.scene`, shared with every runner).
    ``resend_s``: lockstep only, how often a tick's samples are re-published while waiting.
    """

    robot: str = "sim"
    name: str = "sim-base"
    mode: Literal["lockstep", "realtime"] = "lockstep"
    seed: int = 0
    scene: SceneConfig = SceneConfig()
    deadman_s: float = 0.5
    resend_s: float = 0.1
    max_linear: float = 0.5
    max_angular: float = 2.0
    world: WorldConfig = WorldConfig()
    sonar: SonarConfig = SonarConfig()
    camera: CameraConfig = CameraConfig()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.resend_s) and self.resend_s > 0):
            raise ValueError(f"SimBaseConfig.resend_s must be > 0, got {self.resend_s}")
        if self.seed < 0:
            raise ValueError(f"SimBaseConfig.seed must be >= 0, got {self.seed}")


class SimBaseRecorder(Protocol):
    """What the base reports to an optional recorder (e.g. Rerun), after each tick's step."""

    def on_tick(self, t: float, robot: Pose, box: Pose, goal: tuple[float, float]) -> None: ...

    def on_episode(self, start: EpisodeStart) -> None: ...


class SimBaseResult(msgspec.Struct):
    """What a run of the base did. ``loop_latency_s``: per tick (the latest 100,000), from its
    samples leaving the base to the first command for it arriving (lockstep: ticks that
    needed a resend left out; real time: ticks answered after :data:`SENT_KEPT` newer ones
    or never left out).
    ``max_command_gap_s``: the longest time between two commands after the first (what the
    deadman saw)."""

    ticks: int
    episodes: int
    wall_s: float
    dropped: dict[str, int]
    loop_latency_s: list[float]
    max_command_gap_s: float = 0.0
    cpu_s: float = 0.0
    """Processor time (s, all threads) of the run once ready (start-up left out)."""
    recorder_cpu_s: float = 0.0
    """Processor time (s) of its recorder process once started (0 without recording)."""


class SimBase:
    """World, sensors and safety of the base; the nodes' loop (:func:`runtime.node.serve`,
    from :func:`run_sim_base`) feeds it events.

    ``tick`` counts ticks over the whole run (it is never reset, so a command for a tick of an
    earlier episode can never match); published stamps are ``tick * dt``.
    """

    def __init__(self, config: SimBaseConfig, node: Node, recorder: SimBaseRecorder | None) -> None:
        self.config = config
        self.node = node
        self.keys = node.keys
        self.recorder = recorder
        self.lockstep = config.mode == "lockstep"
        self.world = World(config.world)
        self.geometry = default_sonar_geometry()
        self.sonar: SonarRing  # both made per episode, seeded from it
        self.camera: Camera
        self.deadman = Deadman(
            config.deadman_s, config.max_linear, config.max_angular, logger=node.log
        )
        self.clock = RunClock(config.world.dt)
        self.episode = -1
        self.episodes_started = 0
        self.latencies = Timings()
        self._frame: SimFrame
        self._published_at = 0.0
        self._resent = False
        self._scan_next = True
        """Lockstep: whether the next tick's sample gets a sonar scan (its command said so)."""
        self._answered = -1
        """The latest tick a command arrived for (real time: a tick's first one is timed)."""
        self._sent_at: dict[int, float] = {}
        """Real time: when the latest ticks' samples left (tick -> monotonic s), so an answer
        that comes after the next tick was sent is timed too."""
        self._commanded_at: float | None = None
        self.max_command_gap = 0.0
        self.resend_due = math.inf
        self._next_tick: float | None = None
        """Real time: when the next world step is due (None: nothing published yet)."""
        self.start_episode(0)

    @property
    def tick(self) -> int:
        """The run's current tick (:class:`sim.scene.RunClock`)."""
        return self.clock.tick

    @property
    def time(self) -> float:
        """Simulated time of the run (s)."""
        return self.clock.time

    def start_episode(self, episode: int) -> EpisodeStart:
        """Reset world and sensors to the scene of ``episode`` (:func:`sim.scene.scene`)."""
        previous = self.world.box_in_goal() if self.episode >= 0 else False
        start = scene(self.config.scene, self.config.seed, episode)
        name = start.scenario
        reset_world(self.world, start)
        self._scan_next = True  # the new episode's first tick: what the task reads is unknown
        self.sonar = SonarRing(self.geometry, config=self.config.sonar, seed=start.sonar_seed)
        self.camera = Camera(self.config.camera, seed=start.camera_seed)
        self.episode = episode
        self.node.log.info("episode %d: scenario %r at tick %d", episode, name, self.tick)
        started = EpisodeStart(
            episode=episode,
            scenario=name,
            tick=self.tick,
            previous_box_in_goal=previous,
            stamp=self.time,
        )
        if self.recorder is not None:
            self.recorder.on_episode(started)
        return started

    # -- one tick --
    def sense(self, now: float) -> None:
        """Read the sensors of the current tick (in lockstep the sonars only when asked for)
        and publish them."""
        clock = self.clock
        scan = self._scan_next or not self.lockstep
        sonar = clock.stamp(self.sonar.scan(self.world)) if scan else None
        blobs = clock.stamp(self.camera.observe(self.world))
        truth = clock.stamp(self.world.truth(self.episode, self.time))
        self._frame = SimFrame(
            tick=self.tick, odom=self.odometry(now), sonar=sonar, blobs=blobs, truth=truth
        )
        self._publish(now)
        self._resent = False
        if self.recorder is not None:  # after publishing: overlaps the controller's tick
            world = self.world
            self.recorder.on_tick(truth.stamp, world.robot, world.box, world.goal)

    def odometry(self, now: float) -> Odometry:
        """The world's odometry at this tick; at rest while the base is halted."""
        odom = self.clock.stamp(self.world.odometry())
        if self.deadman.apply(now).halted:
            odom = msgspec.structs.replace(odom, linear=0.0, angular=0.0)
        return odom

    def _publish(self, now: float) -> None:
        """In lockstep the tick's :class:`SimFrame` first (the controller waits for it), then
        each sample on its own interface's key (for anyone else listening: a key nobody
        subscribes to costs Zenoh next to nothing)."""
        frame = self._frame
        self._published_at = time.monotonic()  # the loop latency starts as the samples leave
        if not self.lockstep:
            self._sent_at[frame.tick] = self._published_at
            if len(self._sent_at) > SENT_KEPT:
                del self._sent_at[next(iter(self._sent_at))]  # the oldest
        if self.lockstep:
            self.node.publish(self.keys.sim_frame, frame)
        sonar = () if frame.sonar is None else ((self.keys.sonar_ranges, frame.sonar),)
        self.node.publish_together(
            [
                *sonar,
                (self.keys.camera_blobs, frame.blobs),
                (self.keys.sim_truth, frame.truth),
                (self.keys.sim_clock, SimClock(tick=frame.tick, t=self.time)),
                (self.keys.odom, frame.odom),
            ]
        )
        self.resend_due = now + self.config.resend_s if self.lockstep else math.inf

    def resend(self, now: float) -> None:
        """Lockstep: publish the current tick's samples again (odometry refreshed)."""
        self._frame = msgspec.structs.replace(self._frame, odom=self.odometry(now))
        self._publish(now)
        self._resent = True

    def step(self, now: float) -> None:
        """Advance the world one ``dt`` with what the deadman allows, then sense."""
        applied = self.deadman.apply(now)
        self.world.step(applied.linear, applied.angular)
        self.clock.advance()
        self.sense(now)

    # -- events --
    def handle(self, event: Event, now: float) -> None:
        """Act on one validated event from the node's inbox."""
        if isinstance(event, Request) and isinstance(event.message, EpisodeRequest):
            self.clock.advance()  # the new episode's first tick: no old command can match it
            event.reply(self.start_episode(event.message.episode))
            self.episodes_started += 1
            self.sense(now)
        elif isinstance(event, Received) and isinstance(event.message, CmdVel):
            self.command(event.message, now)
        elif isinstance(event, Received) and isinstance(event.message, EStop):
            self.deadman.estop(event.message)

    def command(self, command: CmdVel, now: float) -> None:
        """Take a command; in lockstep, the one for the current tick also steps the world."""
        if self._commanded_at is not None:
            self.max_command_gap = max(self.max_command_gap, now - self._commanded_at)
        self._commanded_at = now
        if not self.lockstep:
            sent = self._sent_at.get(command.tick)
            if sent is not None and command.tick > self._answered:
                self._answered = command.tick
                self.latencies.add(now - sent)
            self.deadman.accept(command, now)
            return
        if command.tick != self.tick:
            return  # an answer to a tick already stepped (a resend crossed it): ignore
        if not self._resent:
            self.latencies.add(now - self._published_at)
        self.deadman.accept(command, now)
        self._scan_next = command.scan_next
        self.step(now)

    @property
    def state(self) -> str:
        """A one-line state for the node's status."""
        halted = self.deadman.apply(time.monotonic()).halted
        return f"episode {self.episode} tick {self.tick}" + (f" halted: {halted}" if halted else "")

    @property
    def finished(self) -> bool:
        """Never: the base serves until it is stopped."""
        return False

    def work(self, now: float) -> float:
        """The first tick's samples out (the first call), then what is due: lockstep, a
        resend while the answer is late; real time, a world step every ``dt``. How long the
        loop may wait for an event until the next is due."""
        if self._next_tick is None:
            self._next_tick = now
            self.sense(now)
        if self.lockstep:
            if now >= self.resend_due:
                self.resend(now)
            return self.resend_due - now
        if now >= self._next_tick:
            self.step(now)
            dt = self.config.world.dt
            self._next_tick = max(self._next_tick + dt, now)  # after a stall, restart the rhythm
        return self._next_tick - now

    def close(self, now: float) -> None:
        """Exit path: hold zero velocity and tell listeners the base is at rest."""
        self.deadman.shutdown()
        self.node.publish(self.keys.odom, self.odometry(now))


def run_sim_base(
    config: SimBaseConfig,
    zenoh: ZenohConfig,
    *,
    hooks: NodeHooks | None = None,
    recorder: SimBaseRecorder | None = None,
    stop: threading.Event | None = None,
) -> SimBaseResult:
    """Run the simulated base until SIGINT/SIGTERM or ``stop``; returns what it did.
    :func:`runtime.node.serve` runs the loop: the node's state line is the episode and
    the tick."""
    keys = Keys(config.robot)
    started = time.monotonic()
    with open_node(zenoh, keys, config.name, stop=stop) as node:
        base = SimBase(config, node, recorder)
        node.subscribe(keys.cmd_vel, CmdVel)
        node.subscribe(keys.estop, EStop)
        node.serve(keys.sim_reset, EpisodeRequest)
        node.serve_constant(keys.sonar_geometry, base.geometry)
        node.log.info("%s base %r up (%s)", config.mode, config.robot, zenoh_summary(zenoh))
        cpu = time.process_time()
        serve(node, base, hooks)
        return SimBaseResult(
            ticks=base.tick,
            episodes=base.episodes_started,
            wall_s=time.monotonic() - started,
            dropped=node.drops.snapshot(),
            loop_latency_s=base.latencies.values(),
            max_command_gap_s=base.max_command_gap,
            cpu_s=time.process_time() - cpu,
        )


def zenoh_summary(zenoh: ZenohConfig) -> str:
    """The endpoints of a Zenoh config, for a log line."""
    return f"listen {zenoh.listen or '-'}, connect {zenoh.connect or '-'}"


SimBaseSetup = NodeSetup[SimBaseConfig]
"""What a simulated base process runs with (config, Zenoh session, log level)."""


def parse_args(
    argv: Sequence[str],
    base: SimBaseSetup | None = None,
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> tuple[SimBaseSetup, argparse.Namespace]:
    """The base's setup from the command line: each option given replaces its value in
    ``base`` (a deployment file's, or the defaults); also the other options (recording,
    result). ``parents`` add options handled by the caller (``--config``). An option whose
    ``dest`` is a field of :class:`SimBaseConfig` replaces it (:func:`runtime.setup.given`)."""
    parser = argparse.ArgumentParser(
        prog="sspql sim-base", description=__doc__.split("\n")[0], parents=list(parents)
    )
    add_node_arguments(parser)
    parser.add_argument("--mode", choices=["lockstep", "realtime"], help="default: lockstep")
    parser.add_argument("--seed", type=int, help="default: 0")
    parser.add_argument(
        "--scenarios", help="comma-separated scenario names, cycled per episode (default: a,b)"
    )
    parser.add_argument("--deadman", dest="deadman_s", type=float,
                        help="seconds without cmd_vel (default: 0.5)")
    parser.add_argument(
        "--dt", type=float, help="seconds per tick (default: 0.1; real time: the odometry period)"
    )
    add_recording_arguments(parser)
    parser.add_argument("--result", default="", help="write the run's result (JSON) here")
    args = parser.parse_args(argv)
    config = base.config if base else SimBaseConfig()
    try:
        config = given(config, args)
        if args.dt is not None:
            world = msgspec.structs.replace(config.world, dt=args.dt)
            config = msgspec.structs.replace(config, world=world)
        if args.scenarios is not None:
            names = tuple(name for name in args.scenarios.split(",") if name)
            scene_config = msgspec.structs.replace(config.scene, scenarios=names)
            config = msgspec.structs.replace(config, scene=scene_config)
    except ValueError as error:
        parser.error(str(error))
    zenoh, level = session_and_level(args, base, listens=True)
    return SimBaseSetup(config, zenoh, level), args


def main(
    argv: Sequence[str],
    base: SimBaseSetup | None = None,
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> int:
    """``sspql sim-base [options]``, under systemd's notify protocol when systemd started it."""
    setup, args = parse_args(argv, base, parents=parents)
    if args.result:
        try:
            writable_parent("--result", args.result)
        except ValueError as error:
            return refuse("sspql sim-base", error)
    configure_logging(setup.log_level)
    with open_recording(args) as recording, supervised() as hooks:
        recorder = sim_recorder(recording, setup.config.world)
        result = run_sim_base(setup.config, setup.zenoh, hooks=hooks, recorder=recorder)
    result.recorder_cpu_s = recording.cpu_s  # known once the recording has closed
    if args.result:
        write_result(args.result, result)
    return 0
