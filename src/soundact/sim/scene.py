"""The MuJoCo scene of the ring-off task: geometry constants, the XML, the wrist camera and a kinematic contact model.

World frame: origin on the table top in front of the (not modelled) robot base; x forward, y left, z up; metres.
The end effector is a mocap body whose origin is the press tip. It only translates, so its frame stays aligned with
the world frame and the two microphones always lie along the world y axis (left = +y).

The arm is kinematic: MuJoCo places and renders the bodies, and contact is resolved here analytically against
axis-aligned obstacle footprints (the tip is a sphere that may not enter the table, the clocks or the clutter).
That keeps a step deterministic and cheap; there are no forces.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

# -- the table and the reachable workspace -------------------------------------------------------------------------
TABLE_X = (-0.10, 1.00)
TABLE_Y = (-0.80, 0.80)
TABLE_THICKNESS = 0.04
TABLE_HEIGHT = 0.76  # table top above the floor (the room model uses it)
TIP_RADIUS = 0.008
# tip-centre limits; the lower z limit is the table contact itself
WORKSPACE_LOW = np.array([0.15, -0.75, TIP_RADIUS])
WORKSPACE_HIGH = np.array([0.85, 0.75, 0.45])

# -- the end effector (offsets from the tip, end-effector frame = world axes) --------------------------------------
CAMERA_OFFSET = np.array([-0.02, 0.0, 0.16])
CAMERA_PITCH_DEG = 72.0  # optical axis below the horizontal, looking forward (+x)
CAMERA_FOVY_DEG = 50.0
MIC_SPACING = 0.16  # the paper's rig has the two microphones either side of the camera
WRIST_HALF = np.array([0.03, 0.065, 0.025])  # the wrist block between the microphones (the "head" that shadows)
WRIST_OFFSET = CAMERA_OFFSET + np.array([-0.035, 0.0, 0.01])

# -- the alarm clock ------------------------------------------------------------------------------------------------
CLOCK_HALF = np.array([0.04, 0.06, 0.035])  # body box half sizes; the body stands on the table
CLOCK_TOP = 2 * CLOCK_HALF[2]
TAG_HALF = np.array([0.0175, 0.0175, 0.003])  # the red tag (snooze button) on the top, at its centre
TAG_TOP = CLOCK_TOP + 2 * TAG_HALF[2]
BELL_RADIUS = 0.014
BELL_Y = 0.045
SOUND_HEIGHT = 0.05  # where the clock's sound is emitted (inside the body, under the bells)

N_CLUTTER_BOXES = 8
N_CLUTTER_CYLINDERS = 6
CLUTTER_MAX_HEIGHT = 0.14


def camera_rotation() -> np.ndarray:
    """Columns are the camera's x (image right), y (image up) and z (backwards) axes in the world frame."""
    p = math.radians(CAMERA_PITCH_DEG)
    x_cam = np.array([0.0, -1.0, 0.0])  # image right is the robot's right (-y)
    z_cam = -np.array([math.cos(p), 0.0, -math.sin(p)])
    y_cam = np.cross(z_cam, x_cam)
    return np.stack([x_cam, y_cam, z_cam], axis=1)


_CAM_R = camera_rotation()


def camera_position(tip: np.ndarray) -> np.ndarray:
    return np.asarray(tip, dtype=float) + CAMERA_OFFSET


def mic_offsets(spacing: float = MIC_SPACING) -> np.ndarray:
    """[2, 3] microphone offsets from the tip: row 0 the left (+y) microphone, row 1 the right."""
    half = spacing / 2.0
    return np.stack([CAMERA_OFFSET + [0.0, half, 0.0], CAMERA_OFFSET + [0.0, -half, 0.0]])


def mic_layout_camera_frame(spacing: float = MIC_SPACING) -> dict[str, list[float]]:
    """Microphone positions relative to the camera, in the camera frame (x right, y up, z back), for dataset meta."""
    rel = mic_offsets(spacing) - CAMERA_OFFSET
    cam = rel @ _CAM_R  # world -> camera coordinates
    return {"left": [round(float(v), 6) for v in cam[0]], "right": [round(float(v), 6) for v in cam[1]]}


def project(tip: np.ndarray, points: np.ndarray, image_size: int = 224) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (u right, v down) of world points seen from the wrist camera, and whether each is in view."""
    pts = np.atleast_2d(np.asarray(points, dtype=float))
    rel = (pts - camera_position(tip)) @ _CAM_R  # camera coordinates
    depth = -rel[:, 2]
    f = 0.5 * image_size / math.tan(math.radians(CAMERA_FOVY_DEG) / 2)
    with np.errstate(divide="ignore", invalid="ignore"):
        u = 0.5 * image_size + f * rel[:, 0] / depth
        v = 0.5 * image_size - f * rel[:, 1] / depth
    inside = (depth > 1e-3) & (u >= 0) & (u < image_size) & (v >= 0) & (v < image_size)
    return np.stack([u, v], axis=1), inside


def clock_points(clock_xy) -> np.ndarray:
    """Points on the clock's top (corners, edge midpoints, centre) used to decide whether it is in view."""
    x, y = clock_xy
    hx, hy = CLOCK_HALF[0], CLOCK_HALF[1]
    gx, gy = np.meshgrid([-hx, 0.0, hx], [-hy, 0.0, hy])
    return np.stack([x + gx.ravel(), y + gy.ravel(), np.full(9, CLOCK_TOP)], axis=1)


def clock_in_view(tip: np.ndarray, clock_xy, margin_px: float = 0.0, image_size: int = 224) -> bool:
    """Whether any part of the clock's top is inside the wrist image (shrunk by ``margin_px`` on each side)."""
    uv, inside = project(tip, clock_points(clock_xy), image_size)
    ok = inside & (uv[:, 0] >= margin_px) & (uv[:, 0] < image_size - margin_px)
    ok &= (uv[:, 1] >= margin_px) & (uv[:, 1] < image_size - margin_px)
    return bool(ok.any())


# -- obstacles and contact -------------------------------------------------------------------------------------------
CLOCK, DECOY, CLUTTER, TABLE = "clock", "decoy", "clutter", "table"


@dataclass
class Obstacles:
    """Axis-aligned footprints with a top height. kind 0 = box (half sizes hx, hy), 1 = disc (radius hx)."""

    centre: np.ndarray  # [K, 2]
    half: np.ndarray  # [K, 2]
    top: np.ndarray  # [K]
    disc: np.ndarray  # [K] bool
    owner: list[str]  # CLOCK / DECOY / CLUTTER per obstacle
    part: list[str]  # e.g. "body", "tag", "bell"

    @classmethod
    def build(cls, clock_xy, decoy_xy=None, clutter=()) -> Obstacles:
        rows: list[tuple] = []
        for owner, xy in ((CLOCK, clock_xy), (DECOY, decoy_xy)):
            if xy is None:
                continue
            x, y = xy
            rows.append(((x, y), CLOCK_HALF[:2], CLOCK_TOP, False, owner, "body"))
            rows.append(((x, y), TAG_HALF[:2], TAG_TOP, False, owner, "tag"))
            for s in (-1, 1):
                rows.append(((x, y + s * BELL_Y), (BELL_RADIUS, BELL_RADIUS), CLOCK_TOP + BELL_RADIUS, True, owner, "bell"))
        for obj in clutter:
            half = (obj.size[0], obj.size[0]) if obj.shape == "cylinder" else obj.size[:2]
            rows.append((obj.position, half, 2 * obj.size[2], obj.shape == "cylinder", CLUTTER, obj.shape))
        if not rows:
            return cls(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool), [], [])
        return cls(
            centre=np.array([r[0] for r in rows], dtype=float),
            half=np.array([r[1] for r in rows], dtype=float),
            top=np.array([r[2] for r in rows], dtype=float),
            disc=np.array([r[3] for r in rows], dtype=bool),
            owner=[r[4] for r in rows],
            part=[r[5] for r in rows],
        )

    def covering(self, xy: np.ndarray) -> np.ndarray:
        """Which obstacles the tip sphere at ``xy`` overlaps in plan view (footprints grown by the tip radius)."""
        d = np.abs(np.asarray(xy, dtype=float)[None, :2] - self.centre)
        box = np.all(d <= self.half + TIP_RADIUS, axis=1)
        disc = np.hypot(d[:, 0], d[:, 1]) <= self.half[:, 0] + TIP_RADIUS
        return np.where(self.disc, disc, box)

    def surface(self, xy: np.ndarray) -> tuple[float, int]:
        """Height of the surface under the tip at ``xy`` and the index of the obstacle it belongs to (-1 = table)."""
        if not len(self.top):
            return 0.0, -1
        cov = self.covering(xy)
        if not cov.any():
            return 0.0, -1
        tops = np.where(cov, self.top, -np.inf)
        k = int(np.argmax(tops))
        return float(tops[k]), k


def move_tip(tip: np.ndarray, delta: np.ndarray, obstacles: Obstacles, substeps: int = 4) -> tuple[np.ndarray, bool]:
    """Move the tip by ``delta`` inside the workspace without entering any obstacle.

    Returns the new tip position and whether the motion pushed down against a surface (a press). Motion is split
    into substeps so that a fast lateral move cannot jump over an obstacle's edge; a substep that would enter an
    obstacle from the side keeps its x, y (the tip slides up against the wall) and one from above lands on the top.
    """
    p = np.array(tip, dtype=float)
    step = np.asarray(delta, dtype=float) / substeps
    pushed = False
    for _ in range(substeps):
        q = np.clip(p + step, WORKSPACE_LOW, WORKSPACE_HIGH)
        h_q, _ = obstacles.surface(q)
        floor_q = h_q + TIP_RADIUS
        if q[2] < floor_q - 1e-9:
            if p[2] >= floor_q - 1e-6:
                pushed = pushed or step[2] < 0
                q[2] = floor_q  # landed on (or pressing into) the top
            else:
                q[:2] = p[:2]  # side collision: the wall holds the tip back
                h_p, _ = obstacles.surface(p)
                q[2] = max(q[2], h_p + TIP_RADIUS)
                if q[2] <= h_p + TIP_RADIUS + 1e-9 and step[2] < 0:
                    pushed = True
        elif step[2] < 0 and q[2] <= floor_q + 1e-9:
            pushed = True
        p = q
    return p, pushed


# -- the MuJoCo model (coarse tessellation, no textures, no shadows, one light: see bench/sim_speed.md) ---------------
def _clock_geoms(prefix: str) -> str:
    hx, hy, hz = CLOCK_HALF
    t = TAG_HALF
    return f"""
      <geom name="{prefix}_body" type="box" size="{hx} {hy} {hz}" pos="0 0 {hz}" material="clock_body"/>
      <geom name="{prefix}_tag" type="box" size="{t[0]} {t[1]} {t[2]}" pos="0 0 {CLOCK_TOP + t[2]}" rgba="0.85 0.05 0.05 1"/>
      <geom name="{prefix}_bell_l" type="sphere" size="{BELL_RADIUS}" pos="0 {BELL_Y} {CLOCK_TOP}" material="brass"/>
      <geom name="{prefix}_bell_r" type="sphere" size="{BELL_RADIUS}" pos="0 {-BELL_Y} {CLOCK_TOP}" material="brass"/>
      <geom name="{prefix}_face" type="cylinder" size="0.027 0.002" pos="{-hx - 0.002} 0 {hz}" euler="0 90 0" rgba="0.97 0.97 0.95 1"/>
      <geom name="{prefix}_hand1" type="box" size="0.001 0.0015 0.018" pos="{-hx - 0.005} 0 {hz + 0.01}" rgba="0.05 0.05 0.05 1"/>
      <geom name="{prefix}_hand2" type="box" size="0.001 0.014 0.0015" pos="{-hx - 0.005} 0.007 {hz}" rgba="0.05 0.05 0.05 1"/>
      <geom name="{prefix}_foot_l" type="box" size="0.03 0.008 0.004" pos="0 {hy - 0.01} -0.002" rgba="0.2 0.2 0.25 1"/>"""


def _look_at(pos, target) -> str:
    """MuJoCo ``xyaxes`` for a camera at ``pos`` looking at ``target`` with the world's z up."""
    f = np.asarray(target, float) - np.asarray(pos, float)
    f /= np.linalg.norm(f)
    x = np.cross(f, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    y = np.cross(x, f)
    return " ".join(f"{v:.5f}" for v in np.concatenate([x, y]))


def build_xml() -> str:
    """The scene with fixed slots for the clock, the decoy and the clutter; a reset moves and recolours them."""
    cam_r = camera_rotation()
    xy = " ".join(f"{v:.6f}" for v in np.concatenate([cam_r[:, 0], cam_r[:, 1]]))
    cx, cy, cz = CAMERA_OFFSET
    tx = 0.5 * (TABLE_X[0] + TABLE_X[1])
    hx = 0.5 * (TABLE_X[1] - TABLE_X[0])
    hy = 0.5 * (TABLE_Y[1] - TABLE_Y[0])
    wx, wy, wz = WRIST_OFFSET
    whx, why, whz = WRIST_HALF
    ml, mr = mic_offsets()
    clutter = []
    for i in range(N_CLUTTER_BOXES):
        clutter.append(
            f'<body name="clutter_box{i}" pos="0 0 -5"><geom name="clutter_box{i}" type="box" size="0.02 0.02 0.02"/></body>'
        )
    for i in range(N_CLUTTER_CYLINDERS):
        clutter.append(
            f'<body name="clutter_cyl{i}" pos="0 0 -5"><geom name="clutter_cyl{i}" type="cylinder" size="0.02 0.02"/></body>'
        )
    clutter_xml = "\n    ".join(clutter)
    # shadows and multisampling off: on a CPU the offscreen renderer is far faster without them (docs/simulator.md)
    return f"""<mujoco model="ringoff">
  <compiler angle="degree"/>
  <option timestep="0.05" gravity="0 0 0"/>
  <visual>
    <quality shadowsize="0" offsamples="0" numslices="12" numstacks="8"/>
    <global offwidth="640" offheight="640"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.4 0.4 0.4" specular="0 0 0"/>
  </visual>
  <asset>
    <!-- plain colours: texture sampling doubles the software renderer's time per frame -->
    <material name="table" rgba="0.62 0.50 0.38 1"/>
    <material name="floor" rgba="0.28 0.28 0.30 1"/>
    <material name="clock_body" rgba="0.25 0.55 0.85 1"/>
    <material name="brass" rgba="0.85 0.7 0.3 1"/>
  </asset>
  <worldbody>
    <light name="top" pos="0.4 0 2.0" dir="0 0 -1" castshadow="false" diffuse="0.5 0.5 0.5"/>
    <geom name="floor" type="plane" size="4 4 0.1" pos="0 0 {-TABLE_HEIGHT}" material="floor"/>
    <geom name="table" type="box" size="{hx} {hy} {TABLE_THICKNESS / 2}" pos="{tx} 0 {-TABLE_THICKNESS / 2}" material="table"/>
    <camera name="overview" pos="-0.25 -0.95 0.75" xyaxes="{_look_at((-0.25, -0.95, 0.75), (0.45, 0.05, 0.0))}" fovy="50"/>
    <body name="ee" mocap="true" pos="0.45 0 0.25">
      <geom name="tip" type="sphere" size="{TIP_RADIUS}" rgba="0.15 0.15 0.15 1"/>
      <geom name="finger" type="capsule" fromto="0 0 {TIP_RADIUS} 0 0 {cz - 0.02}" size="0.005" rgba="0.7 0.7 0.72 1"/>
      <geom name="wrist" type="box" size="{whx} {why} {whz}" pos="{wx} {wy} {wz}" rgba="0.92 0.92 0.92 1"/>
      <geom name="link" type="capsule" fromto="{wx - 0.01} 0 {wz + whz} {wx - 0.15} 0 {wz + 0.35}" size="0.035" rgba="0.92 0.92 0.92 1"/>
      <geom name="mic_left" type="cylinder" size="0.008 0.012" pos="{ml[0]} {ml[1]} {ml[2]}" euler="90 0 0" rgba="0.1 0.1 0.1 1"/>
      <geom name="mic_right" type="cylinder" size="0.008 0.012" pos="{mr[0]} {mr[1]} {mr[2]}" euler="90 0 0" rgba="0.1 0.1 0.1 1"/>
      <camera name="wrist" pos="{cx} {cy} {cz}" xyaxes="{xy}" fovy="{CAMERA_FOVY_DEG}"/>
    </body>
    <body name="clock" pos="0.5 0.4 0">{_clock_geoms("clock")}
    </body>
    <body name="decoy" pos="0 0 -5">{_clock_geoms("decoy")}
    </body>
    {clutter_xml}
  </worldbody>
</mujoco>
"""


class Scene:
    """The compiled model plus the handles a reset and a step need."""

    def __init__(self):
        import mujoco

        self.mujoco = mujoco
        self.model = mujoco.MjModel.from_xml_string(build_xml())
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._body = {n: mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in ("ee", "clock", "decoy")}
        self._mocap = int(m.body_mocapid[self._body["ee"]])
        self._clutter_boxes = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"clutter_box{i}") for i in range(N_CLUTTER_BOXES)]
        self._clutter_cyls = [
            mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"clutter_cyl{i}") for i in range(N_CLUTTER_CYLINDERS)
        ]
        self._renderers: dict[tuple[int, int], Any] = {}  # mujoco.Renderer (mujoco has no type information)

    def configure(self, clock_xy, decoy_xy=None, clutter=()) -> None:
        """Place the clock, the decoy and the clutter objects for an episode (unused slots go under the floor)."""
        m = self.model
        m.body_pos[self._body["clock"]] = [clock_xy[0], clock_xy[1], 0.0]
        m.body_pos[self._body["decoy"]] = [0.0, 0.0, -5.0] if decoy_xy is None else [decoy_xy[0], decoy_xy[1], 0.0]
        boxes = [o for o in clutter if o.shape == "box"]
        cyls = [o for o in clutter if o.shape == "cylinder"]
        for slots, objs in ((self._clutter_boxes, boxes), (self._clutter_cyls, cyls)):
            for i, b in enumerate(slots):
                g = int(m.body_geomadr[b])
                if i < len(objs):
                    o = objs[i]
                    m.body_pos[b] = [o.position[0], o.position[1], o.size[2]]
                    m.geom_size[g] = o.size if o.shape == "box" else [o.size[0], o.size[2], 0.0]
                    m.geom_rgba[g] = o.rgba
                    m.geom_rbound[g] = float(np.linalg.norm(o.size))  # keep frustum culling right after resizing
                else:
                    m.body_pos[b] = [0.0, 0.0, -5.0]

    def set_tip(self, tip: np.ndarray) -> None:
        self.data.mocap_pos[self._mocap] = tip
        self.mujoco.mj_forward(self.model, self.data)

    def renderer(self, height: int, width: int):
        key = (height, width)
        if key not in self._renderers:
            self._renderers[key] = self.mujoco.Renderer(self.model, height=height, width=width)
        return self._renderers[key]

    def render(self, camera: str = "wrist", size: int | tuple[int, int] = 224) -> np.ndarray:
        h, w = (size, size) if isinstance(size, int) else size
        r = self.renderer(h, w)
        r.update_scene(self.data, camera=camera)
        return r.render()

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()
