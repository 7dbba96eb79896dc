"""``sspql emulator hil-world``: the world model behind wire-level emulators of the hardware.

One process runs, in real time, :class:`~sim.world.World` and the three emulators the real
drivers talk to, configured from the same deployment file as the drivers (``config/hil.toml``)
so the emulated hardware is the configured robot:

- the ODrive pair (:mod:`sim.emulators.odrive`) behind an SLCAN adapter on a pty
  (:mod:`sim.emulators.slcan`), linked at ``drivers.can_base.bus.channel``; the world moves by
  the wheel travel the motors made (with the world's own slip and bias on top, so odometry
  drifts from the truth as on a real floor);
- the sonar ring (:mod:`sim.emulators.sonar_ring`) writing MAVLink 2 from
  :class:`~sim.sensors.SonarRing` scans to a pty linked at ``drivers.sonar.port``;
- the camera (:mod:`sim.emulators.camera_source`) rendering frames into the frame file
  ``drivers.camera.device``.

Every world period ``dt`` it steps the world, sends a sonar scan and a frame, and publishes
:class:`~interfaces.messages.SimTruth`; like the simulated base it serves ``sim/reset``
(an :class:`~interfaces.messages.EpisodeRequest` starts the next scenario). The pty paths are
printed and, with ``--ports-file``, written as JSON, so drivers can be started against them.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from drivers.camera_config import CameraDriverConfig
from drivers.camera_model import field_of_view
from drivers.can_base import CanBaseConfig
from drivers.kinematics import DiffDrive
from drivers.runner import DriverSetup, parse_driver_args
from drivers.sonar_config import SonarDriverConfig
from interfaces.keys import Keys
from interfaces.messages import EpisodeRequest, EpisodeStart, SimTruth
from interfaces.session import ZenohConfig
from runtime.node import Node, Request, configure_logging, open_node
from sim.emulators.camera_source import CameraEmulator
from sim.emulators.odrive import OdriveEmulatorConfig, OdrivePair
from sim.emulators.slcan import SlcanPty
from sim.emulators.sonar_ring import SonarRingPty
from sim.render import FrameRenderer, RenderConfig
from sim.scene import SceneConfig, reset_world, scene
from sim.sensors import CameraConfig, SonarRing
from sim.world import World, WorldConfig

log = logging.getLogger(__name__)

NAME = "hil-world"
POLL_S = 0.001
"""The ODrive emulation's period: frames are answered within a millisecond."""


@dataclass(frozen=True, slots=True)
class HardwareConfig:
    """The drivers' configurations: what the emulated hardware must look like."""

    can_base: CanBaseConfig
    sonar: SonarDriverConfig
    camera: CameraDriverConfig

    def __post_init__(self) -> None:
        bus = self.can_base.bus
        if bus.interface != "slcan":
            raise ValueError(
                f"drivers.can_base.bus.interface must be 'slcan' for the HIL run "
                f"(the emulator is an SLCAN adapter), not {bus.interface!r}"
            )
        if self.camera.source != "file":
            raise ValueError("drivers.camera.source must be 'file' for the HIL run")


class HilWorld:
    """World plus emulators; :meth:`step` advances it by the wall clock."""

    def __init__(
        self,
        hardware: HardwareConfig,
        *,
        world: WorldConfig | None = None,
        scene: SceneConfig | None = None,
        seed: int = 0,
        odrive: OdriveEmulatorConfig | None = None,
    ) -> None:
        self.hardware = hardware
        self.scene = scene or SceneConfig()
        self.seed = seed
        self.world = World(world)
        self.drive = DiffDrive(hardware.can_base.kinematics)
        can = hardware.can_base
        self.nodes = (can.left_node, can.right_node)
        self.can = SlcanPty(link=can.bus.channel)  # links left by a killed run are replaced
        self.odrive = OdrivePair(self.can, self.nodes, odrive)
        self.geometry = hardware.sonar.geometry()
        try:
            self.sonar = SonarRingPty(self.geometry, link=hardware.sonar.port)
        except OSError:
            self.can.shutdown()
            raise
        self.sonar_model = SonarRing(self.geometry, seed=seed)
        intrinsics = hardware.camera.segmenter.intrinsics
        renderer = FrameRenderer(
            CameraConfig(fov=field_of_view(intrinsics.width, intrinsics.fx)),
            RenderConfig(width=intrinsics.width, height=intrinsics.height),
            seed=seed,
        )
        camera_path = Path(hardware.camera.device)
        camera_path.parent.mkdir(parents=True, exist_ok=True)
        self.camera = CameraEmulator(camera_path, renderer)
        self.episode = -1
        self._started = time.monotonic()
        self._next_world = self._started
        self._positions = self._motor_positions()
        self.start_episode(0)

    def ports(self) -> dict[str, str]:
        """Where the drivers connect: the pty paths, their stable links, the frame file."""
        return {
            "can": self.can.path,
            "can_link": str(self.can.link or ""),
            "sonar": self.sonar.path,
            "sonar_link": str(self.sonar.link or ""),
            "camera": str(self.camera.path),
        }

    def start_episode(self, episode: int) -> EpisodeStart:
        """Put robot and box where scenario ``episode`` starts them (the motors keep turning
        from where they are, as a robot carried back to its start would)."""
        previous = self.world.box_in_goal() if self.episode >= 0 else False
        start = scene(self.scene, self.seed, episode)
        name = start.scenario
        reset_world(self.world, start)
        self.sonar_model = SonarRing(self.geometry, seed=start.sonar_seed)
        self.episode = episode
        log.info("episode %d: scenario %r", episode, name)
        return EpisodeStart(
            episode=episode,
            scenario=name,
            tick=self.world.tick,
            previous_box_in_goal=previous,
            stamp=time.monotonic(),
        )

    def step(self, now: float) -> SimTruth | None:
        """Serve the CAN bus; every ``dt`` also move the world and emit sonar and camera.

        Returns the ground truth when the world stepped.
        """
        frame = self.can.recv(timeout=POLL_S)
        while frame is not None:
            self.odrive.handle(frame)
            frame = self.can.recv(timeout=0.0)
        self.odrive.advance(now)
        if now < self._next_world:
            return None
        dt = self.world.config.dt
        self._next_world = max(self._next_world + dt, now)
        positions = self._motor_positions()
        left, right = self.drive.wheel_distances(
            positions[0] - self._positions[0], positions[1] - self._positions[1]
        )
        self._positions = positions
        self.world.step(0.5 * (left + right) / dt, (right - left) / self.drive.config.track / dt)
        self.sonar.send_scan(self.sonar_model.scan(self.world), int(1e3 * (now - self._started)))
        self.camera.publish(self.world, now)
        return self.world.truth(self.episode, now)

    def close(self) -> None:
        """Remove the ptys, links and the frame file."""
        self.can.shutdown()
        self.sonar.close()
        self.camera.close()

    def _motor_positions(self) -> tuple[float, float]:
        return (self.odrive.axis(self.nodes[0]).position, self.odrive.axis(self.nodes[1]).position)


def run_hil_world(
    hil: HilWorld,
    zenoh: ZenohConfig,
    keys: Keys,
    *,
    stop: threading.Event | None = None,
    duration: float | None = None,
) -> None:
    """Run the emulators in real time as node ``hil-world`` until stopped (or ``duration`` s)."""
    with open_node(zenoh, keys, NAME, stop=stop) as node:
        node.serve(keys.sim_reset, EpisodeRequest)
        end = math.inf if duration is None else time.monotonic() + duration
        while not node.stopping and time.monotonic() < end:
            now = time.monotonic()
            truth = hil.step(now)
            if truth is not None:
                node.publish(keys.sim_truth, truth)
                _serve(hil, node)
            node.report(lambda: f"episode {hil.episode} tick {hil.world.tick}", now)


def _serve(hil: HilWorld, node: Node) -> None:
    """Answer pending episode requests (checked once per world step)."""
    while (event := node.next_event(0.0)) is not None:
        if isinstance(event, Request) and isinstance(event.message, EpisodeRequest):
            event.reply(hil.start_episode(event.message.episode))


def main(
    argv: list[str],
    base: DriverSetup[HardwareConfig] | None = None,
    *,
    parents: Sequence[argparse.ArgumentParser] = (),
) -> int:
    """``sspql emulator hil-world [--config FILE] [--ports-file FILE] [options]``: ``base``
    holds the drivers' sections of the deployment file (:mod:`sspql.nodes`), paths resolved;
    without one, the drivers' defaults (refused: they are not the emulated hardware)."""
    try:
        setup, args = parse_driver_args(
            "sspql emulator hil-world", __doc__.split("\n")[0], argv, base, _default_hardware,
            parents=parents, options=_options,
        )
    except ValueError as error:
        print(f"sspql emulator hil-world: {error}", file=sys.stderr)
        return 2
    configure_logging(setup.log_level)
    scenarios = tuple(name for name in args.scenarios.split(",") if name)
    try:
        hil = HilWorld(setup.config, scene=SceneConfig(scenarios=scenarios), seed=args.seed)
    except (ValueError, OSError) as error:  # a bad scenario, a device path it cannot take
        print(f"sspql emulator hil-world: {error}", file=sys.stderr)
        return 2
    try:
        ports = hil.ports()
        print(json.dumps(ports), flush=True)
        if args.ports_file is not None:
            temporary = args.ports_file.with_name(args.ports_file.name + ".tmp")
            temporary.write_text(json.dumps(ports, indent=2))
            temporary.replace(args.ports_file)
        run_hil_world(hil, setup.zenoh, Keys(setup.robot), duration=args.duration)
    finally:
        hil.close()
    return 0


def _options(parser: argparse.ArgumentParser) -> None:
    """The emulator's own options, beside a driver's."""
    parser.add_argument("--ports-file", type=Path, help="write the pty paths here as JSON")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--scenarios", default="a,b", help="comma-separated, cycled per episode")
    parser.add_argument("--duration", type=float, help="stop after this many seconds")


def _default_hardware() -> HardwareConfig:
    """The drivers' defaults, paths relative to the working directory (a ValueError: they
    are real hardware, not what the emulators stand in for)."""
    cwd = Path.cwd()
    return HardwareConfig(CanBaseConfig().resolved(cwd), SonarDriverConfig().resolved(cwd),
                          CameraDriverConfig().resolved(cwd))
