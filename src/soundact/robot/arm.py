"""The ``Arm`` protocol, a safety wrapper that clamps every command, and adapters for real arms.

An arm reads its end-effector state (position in metres, orientation as a unit quaternion x, y, z, w, and a gripper
value in [0, 1]), takes one relative move per control step (a translation in the base frame, optionally a rotation
vector), and stops. :class:`SafeArm` wraps any of them: each command is refused if it is not finite, its speed is
clamped (along each axis and in norm) and the target is clamped into the workspace box; every clamp is logged. A
measured pose outside the box, or (``on_limit: stop``) any command that needed clamping, is a
:class:`~.errors.WorkspaceError` instead, and the loop stops the arm.

Adapters: :class:`FrankaArm` (Franka Research 3 through franky-control) and :class:`URArm` (Universal Robots through
ur-rtde); both import their library when constructed. The simulator's adapter is :class:`.sim_rig.SimArm`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from .errors import ArmError, RigError, WorkspaceError

log = logging.getLogger(__name__)


def _unsafe(msg: str) -> Exception:
    from ..runtime.errors import UnsafeActionError  # deferred: the runtime package loads torch

    return UnsafeActionError(msg)


@dataclass
class ArmState:
    position: np.ndarray  # [3] m, base frame
    orientation: np.ndarray | None = None  # [4] unit quaternion x, y, z, w
    gripper: float = 0.0  # 0 closed .. 1 open (the simulator: 1 while pressing)

    def vector(self, dim: int) -> np.ndarray:
        """The policy's state: position (3), + gripper (4), position + quaternion (7), + gripper (8), as the
        synchroniser stores it (pose then gripper)."""
        parts: dict[int, list[Any]] = {3: [self.position], 4: [self.position, [self.gripper]]}
        if self.orientation is not None:
            parts.update({7: [self.position, self.orientation], 8: [self.position, self.orientation, [self.gripper]]})
        if dim not in parts:
            have = "3, 4, 7 or 8" if self.orientation is not None else "3 or 4 (this arm reports no orientation)"
            raise ArmError(f"the policy's state_dim is {dim}; an arm state gives {have} values")
        return np.concatenate([np.asarray(p, np.float64).ravel() for p in parts[dim]]).astype(np.float32)


class Arm(Protocol):
    def read_state(self) -> ArmState: ...

    def move_relative(self, translation: np.ndarray, rotation: np.ndarray | None = None) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...


@dataclass
class LimitStats:
    commands: int = 0
    clamped_speed: int = 0
    clamped_workspace: int = 0
    log: list[str] = field(default_factory=list, repr=False)


class SafeArm:
    """Workspace and speed limits around an :class:`Arm`; every command goes through :meth:`move_relative`.

    ``max_speed`` (m/s, norm) and ``max_axis_speed`` (m/s, each axis) become per-step limits at ``control_rate``.
    """

    def __init__(self, arm, low, high, *, control_rate: float, max_speed: float | None = None,
                 max_axis_speed: float | None = None, max_rotation_speed: float | None = None,
                 on_limit: str = "clamp", where: str = "rig", tolerance: float = 0.005):
        self.arm = arm
        self.low, self.high = np.asarray(low, float), np.asarray(high, float)
        dt = 1.0 / float(control_rate)
        self.max_step = None if max_speed is None else max_speed * dt
        self.max_axis_step = None if max_axis_speed is None else max_axis_speed * dt
        self.max_rot_step = None if max_rotation_speed is None else max_rotation_speed * dt
        if on_limit not in ("clamp", "stop"):
            raise RigError(f"{where}: limits.on_limit: expected 'clamp' or 'stop', got {on_limit!r}")
        self.on_limit, self.where, self.tolerance = on_limit, where, tolerance
        self.stats = LimitStats()
        self.stopped = 0

    def read_state(self) -> ArmState:
        return self.arm.read_state()

    def _box(self) -> str:
        return f"workspace low {self.low.tolist()} high {self.high.tolist()} ({self.where}: workspace)"

    def _clamped(self, what: str) -> None:
        msg = f"command {self.stats.commands}: {what}"
        self.stats.log.append(msg)
        if self.on_limit == "stop":
            raise WorkspaceError(f"{msg}; the rig says limits.on_limit: stop")
        log.warning("%s (clamped)", msg)

    def move_relative(self, translation, rotation=None) -> None:
        self.stats.commands += 1
        d = np.asarray(translation, dtype=np.float64).reshape(-1)
        if d.shape != (3,):
            raise _unsafe(f"command {self.stats.commands}: a translation needs 3 values, got shape {list(d.shape)}")
        if not np.isfinite(d).all():
            raise _unsafe(f"command {self.stats.commands}: translation {d.tolist()} is not finite; nothing was sent")
        r = None
        if rotation is not None:
            r = np.asarray(rotation, dtype=np.float64).reshape(-1)
            if r.shape != (3,) or not np.isfinite(r).all():
                raise _unsafe(f"command {self.stats.commands}: rotation must be 3 finite values, got {r.tolist()}")
        pos = np.asarray(self.arm.read_state().position, float)
        if np.any(pos < self.low - self.tolerance) or np.any(pos > self.high + self.tolerance):
            raise WorkspaceError(f"the end effector is at {np.round(pos, 4).tolist()}, outside the {self._box()}: "
                                 "move it back by hand before running")
        if self.max_axis_step is not None and np.any(np.abs(d) > self.max_axis_step):
            self.stats.clamped_speed += 1
            c = np.clip(d, -self.max_axis_step, self.max_axis_step)
            self._clamped(f"step {np.round(d, 4).tolist()} m exceeds {self.max_axis_step:.4f} m per axis -> "
                          f"{np.round(c, 4).tolist()}")
            d = c
        n = float(np.linalg.norm(d))
        if self.max_step is not None and n > self.max_step:
            self.stats.clamped_speed += 1
            c = d * (self.max_step / n)
            self._clamped(f"step of {n:.4f} m exceeds the speed limit ({self.max_step:.4f} m per step) -> "
                          f"{np.round(c, 4).tolist()}")
            d = c
        target = pos + d
        inside = np.clip(target, self.low, self.high)
        if np.any(inside != target):
            self.stats.clamped_workspace += 1
            self._clamped(f"target {np.round(target, 4).tolist()} is outside the {self._box()} -> "
                          f"{np.round(inside, 4).tolist()}")
            d = inside - pos
        if r is not None and self.max_rot_step is not None:
            a = float(np.linalg.norm(r))
            if a > self.max_rot_step:
                self.stats.clamped_speed += 1
                self._clamped(f"rotation of {a:.4f} rad exceeds {self.max_rot_step:.4f} rad per step")
                r = r * (self.max_rot_step / a)
        self.arm.move_relative(d, r)

    def stop(self) -> None:
        self.stopped += 1
        self.arm.stop()

    def close(self) -> None:
        self.arm.close()

    def __getattr__(self, name):  # done / outcome of the simulator's adapter, etc.
        return getattr(self.arm, name)


class FakeArm:
    """An arm that moves exactly as commanded (tests); records every command and stop."""

    def __init__(self, position=(0.5, 0.0, 0.3), gripper: float = 0.0):
        self.position = np.array(position, float)
        self.gripper = float(gripper)
        self.commands: list[np.ndarray] = []
        self.stops = 0
        self.closed = False

    def read_state(self) -> ArmState:
        return ArmState(self.position.copy(), None, self.gripper)

    def move_relative(self, translation, rotation=None) -> None:
        d = np.asarray(translation, float)
        self.commands.append(d.copy())
        self.position = self.position + d

    def stop(self) -> None:
        self.stops += 1

    def close(self) -> None:
        self.closed = True


class FrankaArm:
    """A Franka Research 3 through franky-control (``pip install franky-control``, matching your libfranka).

    Each step sends an absolute Cartesian target (current pose + the step, orientation kept or rotated in the base
    frame) asynchronously, so the next step's target replaces it: franky's own ``ReferenceType.Relative`` moves in
    the end-effector frame, while the policy's actions are base-frame translations.
    """

    def __init__(self, cfg, where: str = "rig"):
        try:
            import franky
        except ImportError as exc:
            raise RigError(f"{where}: arm.kind franka needs franky-control ({exc}); pip install franky-control") from None
        self._f = franky
        try:
            self.robot = franky.Robot(cfg.host)
            self.robot.recover_from_errors()
            self.robot.relative_dynamics_factor = cfg.dynamics_factor
            self.gripper = franky.Gripper(cfg.host) if cfg.gripper else None
        except Exception as exc:  # noqa: BLE001 - franky's network / version errors
            raise ArmError(f"{where}: arm.host: cannot connect to the Franka at {cfg.host} ({exc}); is FCI enabled?") from None
        self.max_width = cfg.gripper_max_width

    def read_state(self) -> ArmState:
        pose = self.robot.current_cartesian_state.pose.end_effector_pose
        width = float(self.gripper.width) / self.max_width if self.gripper is not None else 0.0
        return ArmState(np.array(pose.translation, float), np.array(pose.quaternion, float), width)

    def move_relative(self, translation, rotation=None) -> None:
        from scipy.spatial.transform import Rotation

        pose = self.robot.current_cartesian_state.pose.end_effector_pose
        q = np.array(pose.quaternion, float)
        if rotation is not None:
            q = (Rotation.from_rotvec(rotation) * Rotation.from_quat(q)).as_quat()
        target = self._f.Affine(list(np.array(pose.translation, float) + translation), list(q))
        try:
            self.robot.move(self._f.CartesianMotion(target), asynchronous=True)
        except Exception as exc:  # noqa: BLE001 - a reflex or a discontinuity: stop, with franky's reason
            raise ArmError(f"the Franka refused the move: {exc}") from None

    def stop(self) -> None:
        try:
            self.robot.stop()
        except Exception as exc:  # noqa: BLE001
            log.warning("franka stop: %s", exc)

    def close(self) -> None:
        self.stop()


class URArm:
    """A Universal Robots arm through ur-rtde (``pip install ur-rtde``): asynchronous ``moveL`` to pose + step."""

    def __init__(self, cfg, where: str = "rig"):
        try:
            import rtde_control
            import rtde_receive
        except ImportError as exc:
            raise RigError(f"{where}: arm.kind ur needs ur-rtde ({exc}); pip install ur-rtde") from None
        try:
            self.ctrl = rtde_control.RTDEControlInterface(cfg.host)
            self.recv = rtde_receive.RTDEReceiveInterface(cfg.host)
        except Exception as exc:  # noqa: BLE001
            raise ArmError(f"{where}: arm.host: cannot connect to the UR controller at {cfg.host} ({exc})") from None
        self.speed, self.acc = cfg.speed, cfg.acceleration

    def read_state(self) -> ArmState:
        from scipy.spatial.transform import Rotation

        p = np.array(self.recv.getActualTCPPose(), float)  # x, y, z, rotation vector
        return ArmState(p[:3], Rotation.from_rotvec(p[3:]).as_quat(), 0.0)

    def move_relative(self, translation, rotation=None) -> None:
        from scipy.spatial.transform import Rotation

        p = np.array(self.recv.getActualTCPPose(), float)
        rv = p[3:] if rotation is None else (Rotation.from_rotvec(rotation) * Rotation.from_rotvec(p[3:])).as_rotvec()
        if not self.ctrl.moveL(list(p[:3] + translation) + list(rv), self.speed, self.acc, True):
            raise ArmError("the UR controller refused moveL (protective stop? check the pendant)")

    def stop(self) -> None:
        try:
            self.ctrl.stopL(2.0)
        except Exception as exc:  # noqa: BLE001
            log.warning("ur stop: %s", exc)

    def close(self) -> None:
        self.stop()
        self.ctrl.stopScript()


def open_arm(cfg, where: str = "rig"):
    return (FrankaArm if cfg.kind == "franka" else URArm)(cfg, where=where)
