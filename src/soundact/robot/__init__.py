"""From the simulator to a robot: microphones, cameras, arms, the rig file, the control loop and the recorder.

- :mod:`.rig`: the rig file (devices, latency offsets, workspace, speed limits); ``kind: sim`` for the simulator.
- :mod:`.audio`: stereo capture with sounddevice (one interface, or two USB mics with drift correction).
- :mod:`.camera`: OpenCV and RealSense cameras; :mod:`.arm`: the ``Arm`` protocol, ``SafeArm``, Franka and UR.
- :mod:`.streams`: the rig's latencies applied to the live streams; :mod:`.loop`: ``run_policy`` and
  ``record_demonstrations``; :mod:`.sim_rig`: the simulator behind the same protocols.

Hardware libraries (sounddevice, opencv, pyrealsense2, franky, ur-rtde) are imported only when a device is opened.
See ``docs/robot.md``.
"""

from .arm import Arm, ArmState, FakeArm, SafeArm
from .errors import (
    ArmError,
    AudioDeviceError,
    CameraError,
    CameraTimeoutError,
    DeviceError,
    RigError,
    RobotError,
    WorkspaceError,
)
from .rig import load_rig, parse_rig

__all__ = ["Arm", "ArmError", "ArmState", "AudioDeviceError", "CameraError", "CameraTimeoutError", "DeviceError",
           "FakeArm", "RigError", "RobotError", "SafeArm", "WorkspaceError", "load_rig", "parse_rig"]
