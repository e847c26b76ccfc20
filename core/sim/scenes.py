"""The paper's three task scenes, built on the one UR5e MJCF with MuJoCo's model editor (MjSpec).

Each scene adds a tool on the flange (with the F/T sensor site at the flange, on the tool's root
body, as on the e-Series where the sensor is in the flange) and the task's fixtures at a
parameterised position: the nominal task centre plus an (dx, dy) offset in metres.

- flat-erase: a whiteboard with an ink arc; an eraser on a spring-loaded holder (slide joint).
- curved-erase: a convex cylinder (axis along y) with an ink arc over its crown; the same eraser.
- peg-in-hole: a 20 mm circular peg and a hole of 22 mm (2 mm clearance), 40 mm deep.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np
import pinocchio as pin

from core.robot import UR5E_MJCF
from core.sim.ink import InkArc, InkGrid
from core.sim.surfaces import Surface
from core.tasks import HOLE_DEPTH_M, TASKS

NOMINAL_CENTER_XY = (-0.45, -0.13)  # in front of the base, where the arm has good manipulability

BOARD_TOP_Z = 0.10
BOARD_SIZE = (0.40, 0.30)
CURVED_RADIUS = 0.25

# Eraser holder (spring-loaded, as the paper's): holder 60 mm, pad 40 x 24 x 20 mm.
HOLDER_LENGTH = 0.06
PAD_HALF = (0.020, 0.012, 0.010)
HOLDER_SPRING_N_PER_M = 1000.0
HOLDER_DAMPING = 15.0
HOLDER_TRAVEL = 0.015

PEG_RADIUS = 0.010
HOLE_RADIUS = 0.011  # 2 mm diametral clearance
HOLE_DEPTH = HOLE_DEPTH_M
PEG_LENGTH = 0.080
PEG_MOUNT_LENGTH = 0.040
PEG_HOLDER_SPRING_N_PER_M = 2000.0
PEG_HOLDER_DAMPING = 20.0
PEG_HOLDER_TRAVEL = 0.015
# The peg's lateral give at its tip: the arm's own joint compliance (the MJCF's position servos are
# rigid), the holder's bushing and the printed peg, in series. Without it a seated peg pressed
# against the hole's wall is a rigid lateral contact, and FDCC with FZI's 10 solver iterations and
# servoj's lag chatters on it into the protective stop (docs/simulated-rig.md: the peg's plant).
PEG_MOUNT_LATERAL_N_PER_M = 20000.0
PEG_MOUNT_LATERAL_DAMPING = 20.0


ARM_GROUP, TOOL_GROUP, SCENE_GROUP = 1, 2, 0
CAMERA_SIZE = (480, 360)


@dataclass
class Scene:
    """A compiled task scene and the facts the simulator, demos and metrics need about it."""

    task: str
    offset: tuple[float, float]
    model: mujoco.MjModel
    tcp_offset: pin.SE3  # flange -> TCP (pad bottom at rest, or peg tip)
    center: np.ndarray  # world task centre (board top centre, or hole top centre)
    surface: Surface | None = None
    arc: InkArc | None = None
    ink: InkGrid | None = None
    ink_texture_id: int = -1
    pad_half: tuple[float, float] = (PAD_HALF[0], PAD_HALF[1])
    hole_top_z: float = 0.0


def _quat_axis_angle(axis: tuple[float, float, float], angle: float) -> list[float]:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    return [float(np.cos(angle / 2)), *(np.sin(angle / 2) * a).tolist()]


def _add_ft_sensor(spec: mujoco.MjSpec, tool_root: mujoco.MjsBody) -> None:
    tool_root.add_site(name="ft_site", pos=[0, 0, 0], size=[0.004, 0, 0], group=4)
    spec.add_sensor(name="ft_force", type=mujoco.mjtSensor.mjSENS_FORCE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_site")
    spec.add_sensor(name="ft_torque", type=mujoco.mjtSensor.mjSENS_TORQUE, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_site")


@dataclass(frozen=True)
class SprungHolder:
    """A tool holder on the flange whose working part slides along the tool axis against a spring
    (travel: how far it can be pushed back into the holder)."""

    length: float
    spring_n_per_m: float
    damping: float
    travel: float


ERASER_HOLDER = SprungHolder(HOLDER_LENGTH, HOLDER_SPRING_N_PER_M, HOLDER_DAMPING, HOLDER_TRAVEL)
# A floating peg holder: pushing the peg home is a compliant contact. A rigid peg on a rigid floor
# closes FDCC's loop through ~15 kN/m of contact stiffness, above what the paper's gains and a 10 Hz
# F/T filter tolerate (shared/notes/fdcc-irlc.md 1.11); it rang at ~30 Hz in this simulator.
PEG_HOLDER = SprungHolder(PEG_MOUNT_LENGTH, PEG_HOLDER_SPRING_N_PER_M, PEG_HOLDER_DAMPING, PEG_HOLDER_TRAVEL)


def _add_sprung_tool(spec: mujoco.MjSpec, holder: SprungHolder, part_name: str) -> mujoco.MjsBody:
    """The tool's root body `tool` (carrying the F/T site) with the holder, and the sliding part."""
    root = spec.body("flange").add_body(name="tool", gravcomp=1)  # payload compensated, as on a UR
    _add_ft_sensor(spec, root)
    root.add_geom(
        name=f"{part_name}_holder",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.025, holder.length / 2, 0],
        pos=[0, 0, holder.length / 2],
        mass=0.3,
        rgba=[0.2, 0.2, 0.22, 1],
        group=TOOL_GROUP,
        contype=2,
        conaffinity=0,
    )
    part = root.add_body(name=part_name, pos=[0, 0, holder.length])
    part.add_joint(  # negative = pushed back into the holder
        name=f"{part_name}_slide",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0, 0, 1],
        range=[-holder.travel, 0.0],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        stiffness=holder.spring_n_per_m,
        springref=0.0,
        damping=holder.damping,
        armature=0.01,
    )
    return part


def _add_eraser(spec: mujoco.MjSpec, pad_half: tuple[float, float]) -> pin.SE3:
    eraser = _add_sprung_tool(spec, ERASER_HOLDER, "eraser")
    eraser.add_geom(
        name="pad",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[pad_half[0], pad_half[1], PAD_HALF[2]],
        pos=[0, 0, PAD_HALF[2]],
        mass=0.05,
        rgba=[0.15, 0.15, 0.5, 1],
        friction=[0.3, 0.005, 0.0001],
        group=TOOL_GROUP,
        contype=2,
        conaffinity=0,
    )
    eraser.add_site(
        name="pad_touch",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[pad_half[0] + 0.002, pad_half[1] + 0.002, 0.004],
        pos=[0, 0, 2 * PAD_HALF[2]],
        group=4,
    )
    spec.add_sensor(name="pad_touch", type=mujoco.mjtSensor.mjSENS_TOUCH, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="pad_touch")
    return pin.SE3(np.eye(3), np.array([0.0, 0.0, HOLDER_LENGTH + 2 * PAD_HALF[2]]))


def _add_peg(spec: mujoco.MjSpec) -> pin.SE3:
    peg = _add_sprung_tool(spec, PEG_HOLDER, "peg_body")
    # 0: rigid laterally (what the scene had before)
    for name, axis in (("peg_body_lateral_x", [1, 0, 0]), ("peg_body_lateral_y", [0, 1, 0])) if PEG_MOUNT_LATERAL_N_PER_M else ():
        peg.add_joint(
            name=name,
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=axis,
            stiffness=PEG_MOUNT_LATERAL_N_PER_M,
            springref=0.0,
            damping=PEG_MOUNT_LATERAL_DAMPING,
            armature=0.01,
        )
    peg.add_geom(
        name="peg",
        # A capsule: a round-nosed peg (the usual lead-in) whose tip contact is one stable point,
        # where a flat cylinder end on the hole's floor rocks between single MPR contacts.
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        size=[PEG_RADIUS, PEG_LENGTH / 2 - PEG_RADIUS, 0],
        pos=[0, 0, PEG_LENGTH / 2],
        mass=0.1,
        rgba=[0.85, 0.6, 0.2, 1],
        friction=[0.2, 0.005, 0.0001],
        group=TOOL_GROUP,
        contype=2,
        conaffinity=0,
    )
    return pin.SE3(np.eye(3), np.array([0.0, 0.0, PEG_MOUNT_LENGTH + PEG_LENGTH]))


def _sheet_mesh(spec: mujoco.MjSpec, surface: Surface, name: str, lift: float = 0.0004) -> None:
    """A textured visual sheet over the surface, vertices in world coordinates, (u, v) -> texcoords."""
    nu = 2 if not surface.curved else 40
    us = np.linspace(-surface.size[0] / 2, surface.size[0] / 2, nu)
    vs = np.linspace(-surface.size[1] / 2, surface.size[1] / 2, 2)
    uu, vv = np.meshgrid(us, vs, indexing="ij")  # [iu, iv]
    pts = surface.point(uu, vv) + lift * surface.normal(uu, vv)
    verts = pts.reshape(-1, 3)
    tex = np.stack([(uu / surface.size[0] + 0.5), (vv / surface.size[1] + 0.5)], -1).reshape(-1, 2)
    faces = []
    for i in range(nu - 1):
        a, b, c, d = 2 * i, 2 * i + 1, 2 * (i + 1), 2 * (i + 1) + 1
        faces += [a, c, d, a, d, b]
    mesh = spec.add_mesh(name=name)
    mesh.uservert = verts.ravel().tolist()
    mesh.usertexcoord = tex.ravel().tolist()
    mesh.userface = faces
    mesh.userfacetexcoord = faces
    mesh.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL


def _add_board(spec: mujoco.MjSpec, surface: Surface, grid: InkGrid) -> None:
    tex = spec.add_texture(name="ink", type=mujoco.mjtTexture.mjTEXTURE_2D, width=grid.nu, height=grid.nv, nchannel=3)
    tex.data = bytes(grid.texture_rgb().tobytes())
    mat = spec.add_material(name="board_mat", texuniform=False, texrepeat=[1, 1])
    mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = "ink"
    world = spec.worldbody
    c = surface.center
    if not surface.curved:
        world.add_geom(
            name="board",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[surface.size[0] / 2, surface.size[1] / 2, 0.01],
            pos=[c[0], c[1], c[2] - 0.01],
            rgba=[0.9, 0.9, 0.9, 1],
            friction=[0.3, 0.005, 0.0001],
            group=SCENE_GROUP,
            contype=1,
            conaffinity=2,
        )
    else:
        world.add_geom(
            name="board",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[surface.radius, surface.size[1] / 2, 0],
            pos=[c[0], c[1], c[2] - surface.radius],
            quat=_quat_axis_angle((1, 0, 0), np.pi / 2),
            rgba=[0.9, 0.9, 0.9, 1],
            friction=[0.3, 0.005, 0.0001],
            group=SCENE_GROUP,
            contype=1,
            conaffinity=2,
        )
    _sheet_mesh(spec, surface, "board_sheet")
    world.add_geom(
        name="board_sheet",
        type=mujoco.mjtGeom.mjGEOM_MESH,
        meshname="board_sheet",
        material="board_mat",
        contype=0,
        conaffinity=0,
        group=SCENE_GROUP,
        mass=0,
    )
    world.add_camera(
        name="board_top", pos=[c[0], c[1], c[2] + 0.65], quat=[1, 0, 0, 0], fovy=38
    )  # looking straight down, image up = +y


def _add_hole(spec: mujoco.MjSpec, center: np.ndarray, n_segments: int = 24) -> None:
    """A hole as a ring of boxes tangent to the hole radius, on a bottom plate."""
    world = spec.worldbody
    wall = 0.03
    half_w = HOLE_RADIUS * np.tan(np.pi / n_segments) + 0.0008
    top = center[2]
    for k in range(n_segments):
        ang = 2 * np.pi * k / n_segments
        r = HOLE_RADIUS + wall / 2
        world.add_geom(
            name=f"hole_wall_{k}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[wall / 2, half_w + wall * np.tan(np.pi / n_segments) / 2, HOLE_DEPTH / 2],
            pos=[center[0] + r * np.cos(ang), center[1] + r * np.sin(ang), top - HOLE_DEPTH / 2],
            quat=_quat_axis_angle((0, 0, 1), ang),
            rgba=[0.35, 0.45, 0.6, 1],
            friction=[0.2, 0.005, 0.0001],
            group=SCENE_GROUP,
            contype=1,
            conaffinity=2,
        )
    world.add_geom(
        name="hole_bottom",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.06, 0.06, 0.01],
        pos=[center[0], center[1], top - HOLE_DEPTH - 0.01],
        rgba=[0.3, 0.38, 0.5, 1],
        group=SCENE_GROUP,
        contype=1,
        conaffinity=2,
    )
    world.add_geom(
        name="hole_pedestal",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.06, 0.06, (top - HOLE_DEPTH - 0.02) / 2],
        pos=[center[0], center[1], (top - HOLE_DEPTH - 0.02) / 2],
        rgba=[0.3, 0.3, 0.32, 1],
        group=SCENE_GROUP,
        contype=0,
        conaffinity=0,
    )


def default_arc(task: str, width: float = 0.008) -> InkArc:
    """The paper's blue arc, in surface coordinates (pattern 0: the trained position)."""
    if task == "flat-erase":
        return InkArc(center=(0.0, -0.09), radius=0.12, start_angle=np.deg2rad(35), end_angle=np.deg2rad(145), width=width)
    return InkArc(center=(0.0, -0.07), radius=0.11, start_angle=np.deg2rad(40), end_angle=np.deg2rad(140), width=width)


def build_scene(
    task: str,
    offset: tuple[float, float] = (0.0, 0.0),
    arc: InkArc | None = None,
    pad_size: tuple[float, float] = (2 * PAD_HALF[0], 2 * PAD_HALF[1]),
    line_width: float = 0.008,
) -> Scene:
    """Compile the MuJoCo model of `task` with its fixtures shifted by `offset` (dx, dy) metres;
    `pad_size` (length, width) and `line_width` in metres (a rig profile's `ink` section)."""
    if task not in TASKS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(TASKS)}")
    dx, dy = (float(x) for x in offset)
    if not (np.isfinite(dx) and np.isfinite(dy)) or max(abs(dx), abs(dy)) > 0.1:
        raise ValueError(f"task offset {offset!r} must be finite and within +-0.10 m on each axis")
    spec = mujoco.MjSpec.from_file(str(UR5E_MJCF))
    spec.modelname = f"ur5e_{task}"
    spec.visual.global_.offwidth = CAMERA_SIZE[0]
    spec.visual.global_.offheight = CAMERA_SIZE[1]
    spec.visual.quality.shadowsize = 0  # shadow maps cost ~10x per frame in software GL
    world = spec.worldbody
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[1.5, 1.5, 0.05],
        rgba=[0.55, 0.55, 0.52, 1],
        group=SCENE_GROUP,
        contype=1,
        conaffinity=2,
    )
    world.add_light(name="key", pos=[-0.3, -0.5, 1.8], dir=[0, 0.2, -1], diffuse=[0.8, 0.8, 0.8])
    world.add_light(name="fill", pos=[-1.0, 0.5, 1.5], dir=[0.5, -0.3, -1], diffuse=[0.35, 0.35, 0.35])
    center_xy = (NOMINAL_CENTER_XY[0] + dx, NOMINAL_CENTER_XY[1] + dy)
    world.add_camera(
        name="front", pos=[center_xy[0] - 0.75, center_xy[1] - 0.0, 0.55], xyaxes=[0, -1, 0, 0.55, 0, 0.835], fovy=50
    )
    scene_kwargs: dict = {}
    if task in ("flat-erase", "curved-erase"):
        pad_half = (pad_size[0] / 2, pad_size[1] / 2)
        tcp = _add_eraser(spec, pad_half)
        surface = Surface(
            center=np.array([center_xy[0], center_xy[1], BOARD_TOP_Z]),
            size=BOARD_SIZE,
            radius=CURVED_RADIUS if task == "curved-erase" else None,
        )
        arc = arc or default_arc(task, line_width)
        grid = InkGrid(BOARD_SIZE)
        grid.draw(arc)
        _add_board(spec, surface, grid)
        scene_kwargs = dict(surface=surface, arc=arc, ink=grid, pad_half=pad_half)
        center = surface.center
    else:
        tcp = _add_peg(spec)
        center = np.array([center_xy[0], center_xy[1], BOARD_TOP_Z])
        _add_hole(spec, center)
        scene_kwargs = dict(hole_top_z=BOARD_TOP_Z)
    model = spec.compile()
    scene = Scene(task=task, offset=(dx, dy), model=model, tcp_offset=tcp, center=center, **scene_kwargs)
    if scene.ink is not None:
        scene.ink_texture_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TEXTURE, "ink")
    return scene
