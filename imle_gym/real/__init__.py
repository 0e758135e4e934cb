"""Real robots over the network: ``imle serve`` next to the arm, ``imle/RealRobot-v0`` on
the policy machine, ``imle record`` for teleoperated demos.

- :mod:`~imle_gym.real.driver`: the :class:`RobotDriver` interface you implement for an
  arm, and :class:`SimDriver`, which serves any ``imle/`` env as a robot.
- :mod:`~imle_gym.real.server`: the control loop, safety limits, watchdog and e-stop.
- :mod:`~imle_gym.real.protocol`: authenticated ZeroMQ messages (HMAC, nonces, no pickle).
- :mod:`~imle_gym.real.client`: requests with timeouts; :mod:`~imle_gym.real.record`:
  demo recording from a teleop source.
"""

from imle_gym.real.client import RobotClient, RobotConnectionError, RobotRefused
from imle_gym.real.driver import RobotDriver, SimDriver, load_driver
from imle_gym.real.safety import SafetyLimits, UnsafeAction
from imle_gym.real.server import RobotServer

__all__ = ["RobotClient", "RobotConnectionError", "RobotDriver", "RobotRefused",
           "RobotServer", "SafetyLimits", "SimDriver", "UnsafeAction", "load_driver"]
