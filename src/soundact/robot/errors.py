"""The robot kit's errors: each says which device or rig field was wrong; the control loop stops the arm on any.

All are :class:`soundact.SoundactError`; the rig's are also ``ValueError`` (a file to fix), a device's
``RuntimeError`` (hardware that stopped behaving). A NaN action is the runtime's
:class:`~soundact.runtime.errors.UnsafeActionError`.
"""

from __future__ import annotations

from ..errors import SoundactError


class RobotError(SoundactError):
    """Anything the robot kit refuses; the loop stops the arm before it propagates."""


class RigError(RobotError, ValueError):
    """A rig file (or the devices it names) that does not fit: names the file, the field, expected vs got."""


class DeviceError(RobotError, RuntimeError):
    """A device that failed while running (stopped delivering, wrong rate, driver error)."""


class AudioDeviceError(DeviceError):
    """A microphone stream that stalled, dropped too much, or runs at another rate than the rig says."""


class CameraError(DeviceError):
    """A camera that cannot be opened or whose driver failed."""


class CameraTimeoutError(CameraError):
    """A camera that stopped delivering frames for longer than its timeout."""


class ArmError(DeviceError):
    """The arm's driver refused or failed a command."""


class WorkspaceError(RobotError, ValueError):
    """A command or a measured pose outside the rig's workspace where the rig says to stop rather than clamp."""


class NotReady(RobotError):
    """The streams do not yet cover the step's reference time (the loop waits and retries; not shown to users)."""


__all__ = ["ArmError", "AudioDeviceError", "CameraError", "CameraTimeoutError", "DeviceError", "NotReady",
           "RigError", "RobotError", "WorkspaceError"]
