"""The PyBullet office: the stand-in for the paper's TurtleBot office (Section 6.1).

A 6 m x 5 m room with four differently coloured and patterned walls, a tiled
floor and solid furniture as distractors; a ground robot of TurtleBot 2 size
(0.35 m diameter) with a forward camera 0.45 m high, pitched 25 deg down (60 deg
field of view); one target object per episode, placed on the floor.

Motion is kinematic: an action ``(d_alpha, d_v, d_omega)`` rotates the robot, moves
it forward in 1 cm sub-steps and rotates it again (paper Section 6.1). Before each
sub-step PyBullet's collision detection is asked whether the robot's cylinder would
touch a wall, furniture, the obstacle pipe or the target; the first sub-step that
would is not taken, so contacts stop the motion. Rotation in place never collides
(the robot is a cylinder). Frames come from ``ER_TINY_RENDERER`` in DIRECT mode: pure
CPU, no display, bit-identical for the same state.

Coordinates: metres, x to the right along the room's width, y along its depth,
theta in radians counter-clockwise from +x. Angles in actions are degrees, positive
to the left.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re
import shutil
import tempfile

import cv2
import numpy as np
import pybullet as p
import pybullet_data

from dreamjax import actions as A
from dreamjax.geometry import (CAMERA_FORWARD, CAMERA_PITCH_DEG, FOV_DEG, FURNITURE, ROBOT_RADIUS, ROOM_D, ROOM_W,
                               apply_action, camera_eye, goal_flag, room_layout)

WALL_H, WALL_T = 2.5, 0.1
ROBOT_HEIGHT = 0.40
TARGET_SIZE = 0.40  # largest extent of a target after scaling, m
PIPE_RADIUS, PIPE_HEIGHT = 0.06, 1.2
PIPE_AWAY = (-5.0, -5.0)  # m, where the pipe stands outside the room when it is not in use
QUAD_CELL = 0.5  # m, largest cell of the floor, wall and ceiling meshes
NEAR_GAP = (0.0, 0.5)  # m, near starts: robot edge this far from the target edge
FAR_GAP = (0.5, 3.0)  # m, far starts: the same, farther, still facing the target
FACING_JITTER = 0.35  # rad, heading of near and far starts about the target's bearing

# Seven seen targets (pybullet_data paths) and a few never recorded by default.
TARGETS = {
    "duck": "duck_vhacd.urdf",
    "teddy": "teddy_vhacd.urdf",
    "soccerball": "soccerball.urdf",
    "mug": "objects/mug.urdf",
    "sphere": "sphere2red.urdf",
    "cube": "cube.urdf",
    "lego": "lego/lego.urdf",
    # unseen by default
    "domino": "domino/domino.urdf",
    "random_002": "random_urdfs/002/002.urdf",
    "r2d2": "r2d2.urdf",
    "random_000": "random_urdfs/000/000.urdf",
    "random_001": "random_urdfs/001/001.urdf",
}
# Classes of the segmentation masks (``segmentation=True``), for the occupancy baseline.
CLASSES = ("room", "furniture", "target", "obstacle")
SEEN_TARGETS = ("duck", "teddy", "soccerball", "mug", "sphere", "cube", "lego")
UNSEEN_TARGETS = ("domino", "r2d2", "random_000", "random_001", "random_002")
# Forty more of pybullet_data's random objects, never recorded and never used to choose
# settings: the unseen objects learning quality is reported on (``--targets unseen-wide``).
WIDE_UNSEEN_TARGETS = tuple(f"random_{i:03d}" for i in range(100, 140))

@dataclasses.dataclass(frozen=True)
class Observation:
    """What the world shows after a reset or a step.

    image: uint8 (H, W, 3) RGB; pose: float32 (3,) x m, y m, theta rad;
    target_xy: float32 (2,); target_id: index into the world's target list;
    goal: bool, the goal flag of ``geometry.goal_flag``; moved: float, metres actually
    driven by the last action (less than d_v when a contact stopped it); classes:
    uint8 (H, W) index into CLASSES per pixel, when the world renders segmentation.
    """

    image: np.ndarray
    pose: np.ndarray
    target_xy: np.ndarray
    target_id: int
    goal: bool
    moved: float = 0.0
    classes: np.ndarray | None = None


def resolve_target(name: str) -> str:
    """A target name from TARGETS or a URDF path -> an absolute URDF path."""
    if name in TARGETS:
        return os.path.join(pybullet_data.getDataPath(), TARGETS[name])
    if re.fullmatch(r"random_\d{3}", name):  # any of pybullet_data's random_urdfs/NNN
        return os.path.join(pybullet_data.getDataPath(), "random_urdfs", name[-3:], f"{name[-3:]}.urdf")
    if name.endswith(".urdf"):
        path = os.path.abspath(os.path.expanduser(name))
        if not os.path.isfile(path):
            raise FileNotFoundError(f"target URDF not found: {path}")
        return path
    raise ValueError(f"unknown target {name!r}: use one of {sorted(TARGETS)} or a path to a .urdf file")


def _texture(kind: int, size: int = 128) -> np.ndarray:
    """Procedural wall/floor textures (BGR uint8), one distinct pattern per kind."""
    img = np.zeros((size, size, 3), np.uint8)
    if kind == 0:  # beige wall with dark horizontal stripes
        img[:] = (150, 200, 225)
        for y in range(0, size, 32):
            img[y : y + 6] = (70, 100, 130)
    elif kind == 1:  # blue wall with white window panes
        img[:] = (150, 90, 40)
        for x0 in (16, 72):
            cv2.rectangle(img, (x0, 30), (x0 + 40, 90), (240, 240, 240), -1)
            cv2.line(img, (x0 + 20, 30), (x0 + 20, 90), (150, 90, 40), 3)
    elif kind == 2:  # green wall with posters
        img[:] = (80, 150, 60)
        cv2.rectangle(img, (20, 40), (60, 95), (40, 40, 220), -1)
        cv2.rectangle(img, (75, 30), (110, 70), (30, 220, 240), -1)
    elif kind == 3:  # red brick
        img[:] = (40, 50, 160)
        for r, y in enumerate(range(0, size, 16)):
            img[y : y + 2] = (200, 200, 200)
            for x in range((r % 2) * 16, size, 32):
                img[y : y + 16, x : x + 2] = (200, 200, 200)
    elif kind == 5:  # ceiling
        img[:] = (225, 228, 230)
    else:  # grey carpet tiles
        img[:] = (105, 105, 110)
        img[: size // 2, : size // 2] = (125, 125, 128)
        img[size // 2 :, size // 2 :] = (125, 125, 128)
        img[::64] = (60, 60, 60)
        img[:, ::64] = (60, 60, 60)
    return img


class OfficeWorld:
    """The simulated office. One PyBullet DIRECT client per instance.

    ``targets``: names from TARGETS or URDF paths; the episode's target is picked from
    them. ``obstacle``: place a standing pipe between robot and target each episode
    (paper Table VIII). ``actuation_noise``: std of multiplicative noise on d_v and of
    additive noise on the angles (as a fraction of 30 deg); 0 is exact.
    ``segmentation``: every observation also carries a class map (CLASSES).
    """

    def __init__(
        self,
        image_size: int | tuple[int, int] = 64,
        targets=SEEN_TARGETS,
        obstacle: bool = False,
        actuation_noise: float = 0.0,
        segmentation: bool = False,
    ):
        if isinstance(image_size, int):
            image_size = (image_size, image_size)
        self.width, self.height = int(image_size[0]), int(image_size[1])
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size must be at least 8x8, got {self.width}x{self.height}")
        self.target_names = [str(t) for t in targets]
        if not self.target_names:
            raise ValueError("at least one target is needed")
        self.obstacle = bool(obstacle)
        self.actuation_noise = float(actuation_noise)
        if not (self.actuation_noise >= 0):
            raise ValueError(f"actuation_noise must be >= 0, got {actuation_noise}")
        self.segmentation = bool(segmentation)
        self._tmp = tempfile.mkdtemp(prefix="dreamjax-office-")
        self.client = p.connect(p.DIRECT)
        try:
            self._build()
        except Exception:
            self.close()
            raise
        shutil.rmtree(self._tmp, ignore_errors=True)  # loaded: worker processes that never close leave nothing
        self._noise_rng = np.random.default_rng(0)
        self.pose = np.array([1.0, 1.0, 0.0])
        self.target_id = 0
        self.target_xy = np.zeros(2)
        self._place_target(0, (ROOM_W / 2, ROOM_D / 2))

    # -- construction -------------------------------------------------------------
    def _call(self, fn, *args, **kw):
        return fn(*args, physicsClientId=self.client, **kw)

    def _texture_id(self, kind: int) -> int:
        path = os.path.join(self._tmp, f"tex{kind}.png")
        cv2.imwrite(path, _texture(kind))
        return self._call(p.loadTexture, path)

    def _box(self, center, half, rgba, texture=None) -> int:
        vis = self._call(p.createVisualShape, p.GEOM_BOX, halfExtents=half, rgbaColor=rgba)
        col = self._call(p.createCollisionShape, p.GEOM_BOX, halfExtents=half)
        body = self._call(p.createMultiBody, 0, col, vis, basePosition=center)
        if texture is not None:
            self._call(p.changeVisualShape, body, -1, textureUniqueId=texture, rgbaColor=(1, 1, 1, 1))
        return body

    def _collision_box(self, center, half) -> int:
        col = self._call(p.createCollisionShape, p.GEOM_BOX, halfExtents=half)
        return self._call(p.createMultiBody, 0, col, -1, basePosition=center)

    def _cylinder(self, center, radius, height, rgba, mass=0.0) -> int:
        vis = self._call(p.createVisualShape, p.GEOM_CYLINDER, radius=radius, length=height, rgbaColor=rgba)
        col = self._call(p.createCollisionShape, p.GEOM_CYLINDER, radius=radius, height=height)
        return self._call(p.createMultiBody, mass, col, vis, basePosition=center)

    def _quad(self, name, corners, repeat, texture) -> int:
        """A textured, visual-only quad; returns its body id.

        ``corners``: bottom-left, bottom-right, top-right, top-left as seen from the
        side that is drawn (counter-clockwise); the texture repeats ``repeat`` =
        (u, v) times, u along the first edge."""
        path = os.path.join(self._tmp, f"{name}.obj")
        bl, br, _, tl = (np.asarray(c, dtype=np.float64) for c in corners)
        eu, ev = br - bl, tl - bl
        # Subdivide into cells of at most QUAD_CELL m: the tiny renderer drops pixels
        # on very large triangles.
        nu = max(1, int(math.ceil(np.linalg.norm(eu) / QUAD_CELL)))
        nv = max(1, int(math.ceil(np.linalg.norm(ev) / QUAD_CELL)))
        with open(path, "w") as f:
            for j in range(nv + 1):
                for i in range(nu + 1):
                    f.write("v %f %f %f\n" % tuple(bl + eu * i / nu + ev * j / nv))
                    f.write(f"vt {repeat[0] * i / nu} {repeat[1] * j / nv}\n")
            for j in range(nv):
                for i in range(nu):
                    a, b = j * (nu + 1) + i + 1, j * (nu + 1) + i + 2
                    c, d = b + nu + 1, a + nu + 1
                    f.write(f"f {a}/{a} {b}/{b} {c}/{c}\nf {a}/{a} {c}/{c} {d}/{d}\n")
        vis = self._call(p.createVisualShape, p.GEOM_MESH, fileName=path, rgbaColor=(1, 1, 1, 1))
        body = self._call(p.createMultiBody, 0, -1, vis)
        self._call(p.changeVisualShape, body, -1, textureUniqueId=texture)
        return body

    def _build(self):
        self._call(p.setAdditionalSearchPath, pybullet_data.getDataPath())
        W, D, H = ROOM_W, ROOM_D, WALL_H
        e = 0.01  # drawn walls and ceiling stand 1 cm inside their collision boxes (no z-fighting)
        self._quad("floor", [(0, 0, 0), (W, 0, 0), (W, D, 0), (0, D, 0)], (W, D), self._texture_id(4))
        self._quad("ceiling", [(0, 0, H - e), (0, D, H - e), (W, D, H - e), (W, 0, H - e)], (1, 1), self._texture_id(5))
        wall_quads = [  # south, east, north, west; seen from inside the room
            [(W, e, 0), (0, e, 0), (0, e, H), (W, e, H)],
            [(W - e, D, 0), (W - e, 0, 0), (W - e, 0, H), (W - e, D, H)],
            [(0, D - e, 0), (W, D - e, 0), (W, D - e, H), (0, D - e, H)],
            [(e, 0, 0), (e, D, 0), (e, D, H), (e, 0, H)],
        ]
        for k, q in enumerate(wall_quads):
            length = W if k % 2 == 0 else D
            self._quad(f"wall{k}", q, (round(length), 1), self._texture_id(k))
        h = H / 2
        walls = [  # collision boxes behind the quads
            ((W / 2, -WALL_T / 2, h), (W / 2 + WALL_T, WALL_T / 2, h)),
            ((W + WALL_T / 2, D / 2, h), (WALL_T / 2, D / 2 + WALL_T, h)),
            ((W / 2, D + WALL_T / 2, h), (W / 2 + WALL_T, WALL_T / 2, h)),
            ((-WALL_T / 2, D / 2, h), (WALL_T / 2, D / 2 + WALL_T, h)),
        ]
        self.obstacles = [self._collision_box(c, e) for c, e in walls]
        for kind, (x, y), size, rgba in FURNITURE:
            if kind == "box":
                self.obstacles.append(self._box((x, y, size[2] / 2), tuple(s / 2 for s in size), rgba))
            else:
                self.obstacles.append(self._cylinder((x, y, size[1] / 2), size[0], size[1], rgba))
        self.robot = self._cylinder((1, 1, ROBOT_HEIGHT / 2 + 0.005), ROBOT_RADIUS, ROBOT_HEIGHT, (0.15, 0.15, 0.15, 1))
        self.pipe = None
        if self.obstacle:
            self.pipe = self._cylinder((*PIPE_AWAY, PIPE_HEIGHT / 2), PIPE_RADIUS, PIPE_HEIGHT, (0.85, 0.85, 0.85, 1))
        self.target_bodies, self.target_radii, self._offsets = [], [], []
        for name in self.target_names:
            body, radius = self._load_target(resolve_target(name))
            self.target_bodies.append(body)
            self.target_radii.append(radius)
        self._park = (-20.0, -20.0)
        for body in self.target_bodies:
            self._call(p.resetBasePositionAndOrientation, body, (*self._park, 0.0), (0, 0, 0, 1))
        self._proj = self._call(p.computeProjectionMatrixFOV, FOV_DEG, self.width / self.height, 0.05, 12.0)

    def _load_target(self, path: str):
        """Load a URDF as a fixed target scaled so its largest extent is TARGET_SIZE.

        Returns (body id, bounding-circle radius in m, about its base position).
        """
        try:
            probe = self._call(p.loadURDF, path, useFixedBase=True)
        except p.error as e:
            raise ValueError(f"could not load target URDF {path}: {e}") from None
        lo, hi = self._call(p.getAABB, probe)
        self._call(p.removeBody, probe)
        extent = max(hi[i] - lo[i] for i in range(3))
        if not extent > 0:
            raise ValueError(f"target URDF {path} has an empty bounding box")
        scale = TARGET_SIZE / extent
        body = self._call(p.loadURDF, path, useFixedBase=True, globalScaling=scale)
        self._call(p.resetBasePositionAndOrientation, body, (0, 0, 0), (0, 0, 0, 1))
        lo, hi = self._call(p.getAABB, body)
        # Offsets that put the AABB's centre at the placement point and its bottom on the floor.
        self._offsets.append(((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, lo[2]))
        radius = 0.5 * math.hypot(hi[0] - lo[0], hi[1] - lo[1])
        return body, radius

    def close(self):
        if getattr(self, "client", None) is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # -- state --------------------------------------------------------------------
    @property
    def target_radius(self) -> float:
        return self.target_radii[self.target_id]

    def _place_target(self, target_id: int, xy):
        for i, body in enumerate(self.target_bodies):
            if i != target_id:
                self._call(p.resetBasePositionAndOrientation, body, (*self._park, 0.0), (0, 0, 0, 1))
        ox, oy, oz = self._offsets[target_id]
        self._call(p.resetBasePositionAndOrientation, self.target_bodies[target_id],
                   (xy[0] - ox, xy[1] - oy, -oz + 0.001), (0, 0, 0, 1))
        self.target_id = int(target_id)
        self.target_xy = np.asarray(xy, dtype=np.float64)

    def _set_robot(self, x, y):
        self._call(p.resetBasePositionAndOrientation, self.robot, (x, y, ROBOT_HEIGHT / 2 + 0.005), (0, 0, 0, 1))

    def blocked(self, x: float, y: float) -> bool:
        """Would the robot at (x, y) touch a wall, furniture, the pipe or the target?"""
        self._set_robot(x, y)
        others = self.obstacles + [self.target_bodies[self.target_id]] + ([self.pipe] if self.pipe is not None else [])
        for body in others:
            if self._call(p.getClosestPoints, self.robot, body, 0.0):
                return True
        return False

    def _in_sight(self, x: float, y: float, th: float) -> bool:
        """Does the ray from the camera at pose (x, y, th) to the target's centre reach
        the target (or the obstacle pipe, which stands in the way on purpose)? The ray
        starts just outside the robot's own body, which it would otherwise graze."""
        body = self.target_bodies[self.target_id]
        lo, hi = self._call(p.getAABB, body)
        goal = np.array([(a + b) / 2 for a, b in zip(lo, hi)])
        eye = np.array(camera_eye(x, y, th))
        clear = (ROBOT_RADIUS - CAMERA_FORWARD + 0.02) / max(np.hypot(*(goal - eye)[:2]), 1e-6)
        hit = self._call(p.rayTest, tuple(eye + min(clear, 1.0) * (goal - eye)), tuple(goal))[0][0]
        return hit in (body, self.pipe)

    def _free_for_object(self, body, margin: float) -> bool:
        others = self.obstacles + ([self.pipe] if self.pipe is not None and body != self.pipe else [])
        return not any(self._call(p.getClosestPoints, body, o, margin) for o in others if o != body)

    def classes(self, seg: np.ndarray) -> np.ndarray:
        """PyBullet body-id masks (H, W) -> uint8 class maps (index into CLASSES)."""
        out = np.zeros(seg.shape, np.uint8)
        out[np.isin(seg, self.obstacles[4:])] = 1  # furniture (the first four are walls)
        out[np.isin(seg, self.target_bodies)] = 2
        if self.pipe is not None:
            out[seg == self.pipe] = 3
        return out

    def observe(self, moved: float = 0.0) -> Observation:
        classes = None
        if self.segmentation:
            image, seg = self.render(segmentation=True)
            classes = self.classes(seg)
        else:
            image = self.render()
        return Observation(
            image=image,
            classes=classes,
            pose=self.pose.astype(np.float32),
            target_xy=self.target_xy.astype(np.float32),
            target_id=self.target_id,
            goal=goal_flag(self.pose, self.target_xy, self.target_radius),
            moved=moved,
        )

    def reset(self, rng: np.random.Generator, target_id: int | None = None,
              gap: tuple[float, float] | None = None, pipe: bool = True) -> Observation:
        """Start an episode: random target (or ``target_id``) at a random free spot, the
        robot at a random free pose; with ``gap = (lo, hi)`` (e.g. NEAR_GAP, FAR_GAP) the
        robot's edge starts lo-hi m from the target's edge, roughly facing it (heading
        within FACING_JITTER of the target's bearing); a start farther than NEAR_GAP also
        needs nothing between camera and target but the pipe (nearer ones practically
        always see it, and keep the draws of recordings made before far starts existed).
        In the obstacle world ``pipe=False`` takes the pipe out of the room once the start
        is drawn (the same draws and start as with it). All randomness comes from ``rng``."""
        if target_id is None:
            target_id = int(rng.integers(len(self.target_bodies)))
        if not 0 <= target_id < len(self.target_bodies):
            raise ValueError(f"target_id {target_id} out of range for {len(self.target_bodies)} targets")
        self._noise_rng = np.random.default_rng(rng.integers(2**63))
        for _ in range(1000):
            xy = rng.uniform((0.5, 0.5), (ROOM_W - 0.5, ROOM_D - 0.5))
            self._place_target(target_id, xy)
            if self._free_for_object(self.target_bodies[target_id], 0.05):
                break
        else:
            raise RuntimeError("could not place the target in free space")
        for _ in range(1000):
            if gap is not None:
                g = rng.uniform(*gap)
                ang = rng.uniform(-math.pi, math.pi)
                r = ROBOT_RADIUS + self.target_radius + g + 0.01
                x, y = xy[0] + r * math.cos(ang), xy[1] + r * math.sin(ang)
                th = ang + math.pi + rng.uniform(-FACING_JITTER, FACING_JITTER)
            else:
                x, y = rng.uniform((0.3, 0.3), (ROOM_W - 0.3, ROOM_D - 0.3))
                th = rng.uniform(-math.pi, math.pi)
            if self.pipe is not None:
                self._place_pipe(x, y, xy, rng)
            if not self.blocked(x, y) and (gap is None or gap[1] <= NEAR_GAP[1] or self._in_sight(x, y, th)):
                break
        else:
            raise RuntimeError("could not place the robot in free space")
        if self.pipe is not None and not pipe:
            self._stand_pipe(PIPE_AWAY)
        self.pose = np.array([x, y, (th + math.pi) % (2 * math.pi) - math.pi])
        self._set_robot(x, y)
        return self.observe()

    def _place_pipe(self, x, y, target_xy, rng):
        """The obstacle of Table VIII: a standing pipe on the robot-target segment."""
        f = rng.uniform(0.4, 0.6)
        self._stand_pipe((x + f * (target_xy[0] - x), y + f * (target_xy[1] - y)))

    def _stand_pipe(self, xy):
        self._call(p.resetBasePositionAndOrientation, self.pipe, (*xy, PIPE_HEIGHT / 2), (0, 0, 0, 1))

    def step(self, action) -> Observation:
        """Execute one action (d_alpha deg, d_v cm, d_omega deg); raises ValueError on a
        non-finite or out-of-range action."""
        a = A.check(np.asarray(action, dtype=np.float64).reshape(-1), "OfficeWorld.step action").astype(np.float64)
        if a.shape != (3,):
            raise ValueError(f"OfficeWorld.step: expected one action of shape (3,), got {np.shape(action)}")
        if self.actuation_noise > 0:
            n = self._noise_rng.normal(size=3) * self.actuation_noise
            a = a + np.array([30.0 * n[0], a[1] * n[1], 30.0 * n[2]])
            a[1] = max(a[1], 0.0)
        self.pose, moved = apply_action(self.pose, a, self.blocked)
        self._set_robot(self.pose[0], self.pose[1])
        return self.observe(moved)

    def camera(self):
        """(eye, look-at point) of the robot's forward camera at its current pose."""
        x, y, th = self.pose
        c, s = math.cos(th), math.sin(th)
        eye = camera_eye(x, y, th)
        pitch = math.radians(CAMERA_PITCH_DEG)
        look = (eye[0] + c * math.cos(pitch), eye[1] + s * math.cos(pitch), eye[2] + math.sin(pitch))
        return eye, look

    def render(self, width: int | None = None, height: int | None = None, segmentation: bool = False):
        """The robot's view, uint8 (H, W, 3) RGB; with ``segmentation`` also the
        int32 (H, W) body-id mask."""
        w, h = width or self.width, height or self.height
        eye, look = self.camera()
        view = self._call(p.computeViewMatrix, eye, look, (0, 0, 1))
        proj = self._proj if (w, h) == (self.width, self.height) else \
            self._call(p.computeProjectionMatrixFOV, FOV_DEG, w / h, 0.05, 12.0)
        flags = 0 if segmentation else p.ER_NO_SEGMENTATION_MASK
        # The robot's own body is only for collision checks: keep it out of its view.
        self._call(p.resetBasePositionAndOrientation, self.robot, (*self._park, 5.0), (0, 0, 0, 1))
        _, _, rgba, _, seg = self._call(p.getCameraImage, w, h, view, proj, renderer=p.ER_TINY_RENDERER,
                                        flags=flags, shadow=0)
        rgb = np.asarray(rgba, dtype=np.uint8).reshape(h, w, 4)[..., :3].copy()
        if segmentation:
            return rgb, np.asarray(seg, dtype=np.int32).reshape(h, w)
        return rgb

    def layout(self) -> dict:
        """The room as plain data (for manifests and top-down maps)."""
        return {**room_layout(), "target_radii_m": [round(r, 4) for r in self.target_radii]}
