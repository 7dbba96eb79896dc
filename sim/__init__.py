"""The simulated robot: world model, sensor models, Gymnasium envs and hardware emulators.

- :mod:`sim.world`: the room, the pushable box, the goal and the noisy differential-drive
  robot (``World``, ``WorldConfig``, ``Pose``, ``SCENARIOS``).
- :mod:`sim.sensors`: the sonar ring and the colour camera (``SonarRing``, ``Camera``).
- :mod:`sim.geometry`: ray casting and contacts shared by the world and the sensors.
- :mod:`sim.render`: synthetic camera frames for the camera driver's emulator.
- :mod:`sim.envs`: the Gymnasium envs of the learned sub-tasks.

Importing this package registers the envs ("sspql/BoxPushApproach-v0", "sspql/BoxPushTurn-v0")
by entry point only: :mod:`sim.envs` itself is imported when an env is made.
"""

from gymnasium.envs.registration import register as _register

_register(
    id="sspql/BoxPushApproach-v0",
    entry_point="sim.envs:BoxPushApproachEnv",
    max_episode_steps=500,
)
_register(id="sspql/BoxPushTurn-v0", entry_point="sim.envs:BoxPushTurnEnv", max_episode_steps=100)
