"""64x64 RGB rendering of the point mazes inside jit: an exact JAX ray caster of the MJCF scene.

The scene is read from the MuJoCo model itself (:func:`scene_from_model`): the floor plane, one
axis-aligned box per wall, and the agent body's geoms (spheres and boxes in the body frame of a
planar body at ``(x, y, theta)``). Every pixel casts one ray through its centre and takes the
nearest hit with MuJoCo's ``mj_ray`` semantics: the plane is finite and one-sided, a box or
sphere is hit at its nearest intersection at distance >= 0, ties go to the lower geom id, and
the ego camera skips its own body (``bodyexclude``). So depth and geom id per pixel can be
checked against ``mujoco.mj_ray`` on the same model and rays (tests/test_vision.py).

Colour is flat per geom (the model's ``geom_rgba``) times a Lambert term
``ambient + diffuse * max(0, -n . light)`` by the surface normal; rays that hit nothing get the
background colour. Why this and not ``mjx.ray`` (benchmarks/render_throughput.py, results in
benchmarks/results/render_throughput_*.md): ``mjx.ray`` gives only depth and geom id and was
7.9x (ego) and 94x (top-down) slower on an H100 at batch 1024, 17x and 75x on the CPU at batch
64: it casts every ray against every geom type through generic code, while here the walls are a
fixed set of boxes unrolled into one fused kernel, and the top-down camera's walls and floor,
which never move, are cast once at build.

Cameras (:class:`Camera`): ``"ego"`` sits at the agent's x-y at height ``height``, looks along
its heading tilted down by ``tilt_deg``, perspective with ``fov_deg`` (square image, so the
same horizontally and vertically), and does not see the agent's own body; ``"track"``
(MuJoCo's camera mode of that name) sits and looks the same way but along the fixed world
heading ``yaw_deg`` instead of the agent's, so a place looks the same whichever way the agent
faces, and it sees the agent (its heading arrow shows which way it faces); ``"topdown"`` is
orthographic, looking straight down on a square of side ``span`` centred at ``center``, image
right = +x and image up = +y (a true view from above, so the ASCII map, whose rows grow in +y
downwards, appears flipped vertically).
Image row 0 is the top. :func:`camera_mjcf` writes the same camera as an MJCF ``<camera>``.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

_MINVAL = mujoco.mjMINVAL  # a plane is hit only by rays with dz <= -_MINVAL (MuJoCo's rule)
_TINY = 1e-20  # keeps 1/d finite for axis-parallel rays in the slab test
AMBIENT, DIFFUSE = 0.45, 0.55
LIGHT_DIR = (0.35, 0.55, -0.76)  # direction the light travels (normalised at use)
BACKGROUND_RGB = (0.62, 0.74, 0.88)


AGENT_CAMERAS = ("ego", "track")  # the perspective cameras that ride on the agent
MODES = AGENT_CAMERAS + ("topdown",)


@dataclasses.dataclass(frozen=True)
class Camera:
    """A pixel camera; see the module doc for the three modes. All lengths in world units."""

    mode: str  # "ego", "track" or "topdown"
    size: int = 64  # image is size x size
    fov_deg: float = 90.0  # ego: field of view
    height: float = 1.0  # ego: camera z (walls are 2 high, the point sphere's top is at 1)
    tilt_deg: float = 20.0  # ego: pitch below the horizon
    yaw_deg: float = 90.0  # track: the world heading it looks along (degrees from +x; 90: +y)
    center: tuple[float, float] = (0.0, 0.0)  # topdown: x-y of the view centre
    span: float = 0.0  # topdown: side of the square view
    top_z: float = 10.0  # topdown: height of the ray origins

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"mode: must be one of {MODES}, got {self.mode!r}")
        if not (isinstance(self.size, (int, np.integer)) and self.size > 0):
            raise ValueError(f"size: must be a positive integer, got {self.size!r}")
        if self.mode in AGENT_CAMERAS:
            if not math.isfinite(self.yaw_deg):
                raise ValueError(f"yaw_deg: must be finite, got {self.yaw_deg!r}")
            if not 0 < self.fov_deg < 180:
                raise ValueError(f"fov_deg: must lie in (0, 180), got {self.fov_deg!r}")
            if not -90 < self.tilt_deg < 90:
                raise ValueError(f"tilt_deg: must lie in (-90, 90), got {self.tilt_deg!r}")
            if not self.height > 0:
                raise ValueError(f"height: must be above the floor (> 0), got {self.height!r}")
        else:
            if not self.span > 0:
                raise ValueError(f"span: must be positive, got {self.span!r}")
            if not self.top_z > 0:
                raise ValueError(f"top_z: must be above the floor (> 0), got {self.top_z!r}")


def topdown_camera(extent, size: int = 64, margin: float = 0.0) -> Camera:
    """An orthographic top-down camera over ``extent = (xmin, xmax, ymin, ymax)`` (a maze's
    ``spec.extent``), the square view fitting the longer side plus ``margin`` on each side."""
    x0, x1, y0, y1 = extent
    span = max(x1 - x0, y1 - y0) + 2 * margin
    return Camera("topdown", size=size, center=((x0 + x1) / 2, (y0 + y1) / 2), span=span)


def _pixel_grid(size: int):
    """(P,) image-plane coordinates in [-1, 1] of the pixel centres, row-major, row 0 on top."""
    c = (2 * (np.arange(size) + 0.5) / size - 1).astype(np.float32)
    right = np.tile(c, size)
    up = np.repeat(-c, size)
    return right, up


def camera_rays_soa(camera: Camera, qpos: jax.Array):
    """:func:`camera_rays` as 3-tuples ``(ox, oy, oz)``, ``(dx, dy, dz)`` of (P,) arrays."""
    a, b = _pixel_grid(camera.size)
    if camera.mode == "topdown":
        h = camera.span / 2
        o = (jnp.asarray(camera.center[0] + a * h), jnp.asarray(camera.center[1] + b * h),
             jnp.full(a.shape, camera.top_z, jnp.float32))
        zero = jnp.zeros(a.shape, jnp.float32)
        return o, (zero, zero, zero - 1.0)
    if camera.mode == "track":
        yaw = math.radians(camera.yaw_deg)
        ct, st = math.cos(yaw), math.sin(yaw)
    else:
        ct, st = jnp.cos(qpos[2]), jnp.sin(qpos[2])
    tilt = math.radians(camera.tilt_deg)
    ca, sa = math.cos(tilt), math.sin(tilt)
    k = math.tan(math.radians(camera.fov_deg) / 2)
    a, b = k * a, k * b
    # forward (ct ca, st ca, -sa) + a * right (st, -ct, 0) + b * up (ct sa, st sa, ca); up is
    # right x forward. Its length depends on the pixel only.
    fw = jnp.asarray(ca + b * sa)  # the along-heading part
    inv_len = jnp.asarray(1.0 / np.sqrt(a * a + b * b + 1.0).astype(np.float32))
    d = ((ct * fw + st * a) * inv_len, (st * fw - ct * a) * inv_len,
         jnp.asarray((b * ca - sa) * inv_len))
    o = (jnp.full(a.shape, 1.0) * qpos[0], jnp.full(a.shape, 1.0) * qpos[1],
         jnp.full(a.shape, camera.height, jnp.float32))
    return o, d


def camera_rays(camera: Camera, qpos: jax.Array):
    """Ray origins and unit directions ``(P, 3)`` each, ``P = size**2`` row-major, for the agent
    at ``qpos = (x, y, theta)`` (the top-down camera ignores it)."""
    o, d = camera_rays_soa(camera, jnp.asarray(qpos, jnp.float32))
    return jnp.stack(o, -1), jnp.stack(d, -1)


def camera_mjcf(camera: Camera, name: str = "render_cam") -> str:
    """The same camera as an MJCF ``<camera>``: put an ego or track camera inside the agent's
    body and a top-down one in the worldbody (MuJoCo cameras look along their -z, y up, x
    right). A track camera keeps the world orientation it has at ``qpos0``, where the agent's
    heading is 0, so its axes are written in the world frame."""
    if camera.mode in AGENT_CAMERAS:  # heading y in the frame the axes are written in (ego:
        # the body's, 0): right (sin y, -cos y, 0), up (cos y sin t, sin y sin t, cos t)
        t = math.radians(camera.tilt_deg)
        y = math.radians(camera.yaw_deg) if camera.mode == "track" else 0.0
        cy, sy, ct, st = math.cos(y), math.sin(y), math.cos(t), math.sin(t)
        mode = ' mode="track"' if camera.mode == "track" else ""
        return (f'<camera name="{name}"{mode} pos="0 0 {camera.height}" '
                f'fovy="{camera.fov_deg}" xyaxes="{sy} {-cy} 0 {cy * st} {sy * st} {ct}"/>')
    cx, cy = camera.center
    return (f'<camera name="{name}" pos="{cx} {cy} {camera.top_z}" projection="orthographic" '
            f'fovy="{camera.span}" xyaxes="1 0 0 0 1 0"/>')


@dataclasses.dataclass(frozen=True)
class Scene:
    """The renderable geometry of a point-maze model (numpy, float32; ids are MuJoCo geom ids)."""

    floor_geom: int
    floor: np.ndarray  # (5,) cx, cy, z, half_x, half_y
    boxes: np.ndarray  # (nb, 6) static boxes: centre xyz, half sizes xyz
    box_geoms: np.ndarray  # (nb,) int32
    agent_body: int
    agent_spheres: np.ndarray  # (ns, 4) body-frame centre xyz, radius
    sphere_geoms: np.ndarray  # (ns,) int32
    agent_boxes: np.ndarray  # (na, 6) body-frame centre xyz, half sizes xyz
    agent_box_geoms: np.ndarray  # (na,) int32
    rgb: np.ndarray  # (ngeom + 1, 3) colour per geom id; the last row is the background


def scene_from_model(m: mujoco.MjModel, agent_body: str = "torso") -> Scene:
    """Read a maze model: world geoms must be one plane and axis-aligned boxes; the agent body's
    geoms spheres or boxes unrotated in its frame, the body a planar (x, y, theta) one at the
    origin. Raises ``ValueError`` naming the geom that does not fit."""
    bid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, agent_body)
    if bid < 0:
        raise ValueError(f"agent_body: no body named {agent_body!r} in the model")
    if np.any(m.body_pos[bid] != 0) or np.any(m.body_quat[bid] != (1, 0, 0, 0)):
        raise ValueError(f"agent_body: {agent_body!r} must sit at the origin, unrotated")
    floor, boxes, box_ids, spheres, sph_ids, aboxes, abox_ids = None, [], [], [], [], [], []
    for g in range(m.ngeom):
        name = m.geom(g).name or f"#{g}"
        kind, pos, size = m.geom_type[g], m.geom_pos[g], m.geom_size[g]
        if not np.allclose(m.geom_quat[g], (1, 0, 0, 0)):
            raise ValueError(f"geom {name!r}: rotated geoms are not supported by the renderer")
        body = m.geom_bodyid[g]
        if body == 0 and kind == mujoco.mjtGeom.mjGEOM_PLANE and floor is None:
            floor = (g, np.array([pos[0], pos[1], pos[2], size[0], size[1]], np.float32))
        elif body == 0 and kind == mujoco.mjtGeom.mjGEOM_BOX:
            boxes.append(np.r_[pos, size]), box_ids.append(g)
        elif body == bid and kind == mujoco.mjtGeom.mjGEOM_SPHERE:
            spheres.append(np.r_[pos, size[:1]]), sph_ids.append(g)
        elif body == bid and kind == mujoco.mjtGeom.mjGEOM_BOX:
            aboxes.append(np.r_[pos, size]), abox_ids.append(g)
        else:
            raise ValueError(f"geom {name!r}: type {int(kind)} on body {int(body)} is not "
                             "renderable (one world plane, world boxes, agent spheres/boxes)")
    if floor is None:
        raise ValueError("model: no floor plane in the worldbody")
    rgb = np.concatenate([m.geom_rgba[:, :3], [BACKGROUND_RGB]]).astype(np.float32)

    def arr(rows, width):
        return np.asarray(rows, np.float32).reshape(-1, width)

    return Scene(floor_geom=floor[0], floor=floor[1], boxes=arr(boxes, 6),
                 box_geoms=np.asarray(box_ids, np.int32), agent_body=bid,
                 agent_spheres=arr(spheres, 4), sphere_geoms=np.asarray(sph_ids, np.int32),
                 agent_boxes=arr(aboxes, 6), agent_box_geoms=np.asarray(abox_ids, np.int32),
                 rgb=rgb)


# ------------------------------------------------------------------------- ray primitives
# Rays are kept as struct-of-arrays: o = (ox, oy, oz), d = (dx, dy, dz), each (P,). On XLA's CPU
# backend this ran ~5x faster than (P, 3) arrays reduced over their last axis of 3, and the
# per-box constants are Python floats folded into one fused kernel.
def _safe(d):
    return jnp.where(jnp.abs(d) < _TINY, jnp.where(d < 0, -_TINY, _TINY), d)


def _ray_box(o, inv, center, half):
    """Slab test of an axis-aligned box (floats ``center``, ``half``); ``inv`` = 1/d per axis.
    Returns t (P,): the nearest intersection at t >= 0 (the exit if inside), inf if missed."""
    tn, tf = None, None
    for oa, ia, ca, ha in zip(o, inv, center, half):
        lo, hi = (ca - ha - oa) * ia, (ca + ha - oa) * ia
        a, b = jnp.minimum(lo, hi), jnp.maximum(lo, hi)
        tn = a if tn is None else jnp.maximum(tn, a)
        tf = b if tf is None else jnp.minimum(tf, b)
    t = jnp.where(tn < 0, tf, tn)
    return jnp.where((tn <= tf) & (tf >= 0), t, jnp.inf)


def _ray_sphere(o, d, center, radius):
    """Nearest root >= 0 of |o + t d - c| = r for unit d; (P,) t, inf if missed."""
    q = [oa - ca for oa, ca in zip(o, center)]
    b = q[0] * d[0] + q[1] * d[1] + q[2] * d[2]
    c = q[0] * q[0] + q[1] * q[1] + q[2] * q[2] - radius * radius
    disc = b * b - c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t0, t1 = -b - sq, -b + sq
    t = jnp.where(t0 >= 0, t0, t1)
    return jnp.where((disc >= 0) & (t >= 0), t, jnp.inf)


def _ray_floor(o, d, floor):
    """The finite, one-sided floor plane (MuJoCo's rule); (P,) t, inf if missed."""
    cx, cy, z, hx, hy = (float(v) for v in floor)
    down = d[2] <= -_MINVAL
    t = (z - o[2]) / jnp.where(down, d[2], -1.0)
    inside = (jnp.abs(o[0] + t * d[0] - cx) <= hx) & (jnp.abs(o[1] + t * d[1] - cy) <= hy)
    return jnp.where(down & (t >= 0) & inside, t, jnp.inf)


def _keep_nearer(best, t, geom):
    """Fold one primitive into the running (t, geom); strict < keeps the lower geom id."""
    closer = t < best[0]
    return jnp.where(closer, t, best[0]), jnp.where(closer, geom, best[1])


def cast_static(scene: Scene, o, d):
    """Nearest hit among the floor and the wall boxes: ``(t (P,), geom (P,) int32)``, t inf and
    geom -1 where nothing is hit. ``o``, ``d``: 3-tuples of (P,) arrays."""
    t = _ray_floor(o, d, scene.floor)
    best = (t, jnp.where(jnp.isfinite(t), scene.floor_geom, -1).astype(jnp.int32))
    inv = tuple(1.0 / _safe(x) for x in d)
    for box, g in zip(scene.boxes.tolist(), scene.box_geoms.tolist()):  # unrolled: fuses
        best = _keep_nearer(best, _ray_box(o, inv, box[:3], box[3:]), jnp.int32(g))
    return best


def _to_body(qpos, v, shift: bool):
    """World -> agent body frame (rotation by -theta about z, after removing x-y if shift)."""
    c, s = jnp.cos(qpos[2]), jnp.sin(qpos[2])
    x, y = (v[0] - qpos[0], v[1] - qpos[1]) if shift else (v[0], v[1])
    return c * x + s * y, -s * x + c * y, v[2]


def _agent_geoms(scene: Scene):
    """[(geom id, kind, params)] of the agent body in geom-id order (for MuJoCo's tie rule)."""
    geoms = [(int(g), "sphere", sp.tolist()) for sp, g in
             zip(scene.agent_spheres, scene.sphere_geoms)]
    geoms += [(int(g), "box", bx.tolist()) for bx, g in
              zip(scene.agent_boxes, scene.agent_box_geoms)]
    return sorted(geoms)


def cast_agent(scene: Scene, qpos, o, d, best):
    """Fold the agent's geoms at ``qpos = (x, y, theta)`` into ``best = (t, geom)``; the rays go
    into the body frame, where the agent's boxes are axis-aligned."""
    lo, ld = _to_body(qpos, o, True), _to_body(qpos, d, False)
    inv = tuple(1.0 / _safe(x) for x in ld)
    for g, kind, p in _agent_geoms(scene):
        t = _ray_sphere(lo, ld, p[:3], p[3]) if kind == "sphere" else _ray_box(lo, inv, p[:3],
                                                                                 p[3:])
        best = _keep_nearer(best, t, jnp.int32(g))
    return best


def _box_normal(p, center, half):
    """Outward normal of an axis-aligned box at surface points p: the axis where |p - c| / h
    is largest (exact away from edges)."""
    q = [(pa - ca) / ha for pa, ca, ha in zip(p, center, half)]
    aq = [jnp.abs(x) for x in q]
    ax0 = (aq[0] >= aq[1]) & (aq[0] >= aq[2])
    ax1 = ~ax0 & (aq[1] >= aq[2])
    ax2 = ~ax0 & ~ax1
    return tuple(jnp.where(m, jnp.sign(x), 0.0) for m, x in zip((ax0, ax1, ax2), q))


def normals(scene: Scene, qpos, o, d, t, geom):
    """Unit surface normals (3-tuple of (P,)) at the hits ``(t, geom)``; zero where no hit."""
    tt = jnp.where(jnp.isfinite(t), t, 0.0)
    p = tuple(oa + tt * da for oa, da in zip(o, d))
    ng = scene.rgb.shape[0]  # per-geom tables, the last row for "no hit"
    table = np.zeros((ng, 6), np.float32)
    table[:, 3:] = 1.0
    table[scene.box_geoms] = scene.boxes
    gi = jnp.where(geom < 0, ng - 1, geom)
    cols = [jnp.asarray(table[:, i])[gi] for i in range(6)]
    n = _box_normal(p, cols[:3], cols[3:])
    is_floor = geom == scene.floor_geom
    n = tuple(jnp.where(is_floor, float(a == 2), x) for a, x in enumerate(n))
    agent = _agent_geoms(scene)
    if agent:
        c, s = jnp.cos(qpos[2]), jnp.sin(qpos[2])
        lp = _to_body(qpos, p, True)
        for g, kind, prm in agent:
            if kind == "sphere":
                ln = tuple((a - b) / prm[3] for a, b in zip(lp, prm[:3]))
            else:
                ln = _box_normal(lp, prm[:3], prm[3:])
            wn = (c * ln[0] - s * ln[1], s * ln[0] + c * ln[1], ln[2])  # body -> world
            n = tuple(jnp.where(geom == g, w, x) for w, x in zip(wn, n))
    return tuple(jnp.where(geom < 0, 0.0, x) for x in n)


def shade(scene: Scene, geom, normal) -> jax.Array:
    """uint8 colours ``(..., 3)``: geom colour times the Lambert term; background where -1.
    ``normal`` is a 3-tuple of arrays shaped like ``geom``."""
    light = np.asarray(LIGHT_DIR, np.float64) / np.linalg.norm(LIGHT_DIR)
    lam = AMBIENT + DIFFUSE * jnp.maximum(0.0, -sum(float(li) * n for li, n in zip(light, normal)))
    lam = jnp.where(geom < 0, 1.0, lam)
    rgb = jnp.asarray(scene.rgb)[jnp.where(geom < 0, scene.rgb.shape[0] - 1, geom)]
    return jnp.round(jnp.clip(rgb * lam[..., None], 0.0, 1.0) * 255.0).astype(jnp.uint8)


class Renderer:
    """``render(qpos) -> (size, size, 3) uint8`` and ``cast(qpos) -> (depth, geom, normal)`` for
    one agent state ``qpos = (x, y, theta)`` (vmap for a batch; pure, jit-able).

    The ego camera excludes the agent's own body, the track camera sees it; the top-down camera
    casts the walls and the floor once here, at build, and per call only the agent's few geoms.
    """

    def __init__(self, scene: Scene, camera: Camera):
        self.scene, self.camera = scene, camera
        self.shape = (camera.size, camera.size, 3)
        self._static = None
        if camera.mode == "topdown":
            self._static = tuple(np.asarray(x) for x in jax.jit(
                lambda: cast_static(scene, *camera_rays_soa(camera, jnp.zeros(3))))())

    def _hits(self, qpos):
        o, d = camera_rays_soa(self.camera, qpos)
        if self._static is None:
            t, g = cast_static(self.scene, o, d)
            if self.camera.mode == "track":
                t, g = cast_agent(self.scene, qpos, o, d, (t, g))
        else:
            t, g = cast_agent(self.scene, qpos, o, d, tuple(map(jnp.asarray, self._static)))
        return o, d, t, g

    def cast(self, qpos: jax.Array):
        """Per pixel ``depth (size, size)`` (ray length; inf for no hit), ``geom`` (int32 MuJoCo
        geom id, -1 for none) and unit ``normal (size, size, 3)`` (zero for none)."""
        qpos = jnp.asarray(qpos, jnp.float32)
        o, d, t, g = self._hits(qpos)
        n = jnp.stack(normals(self.scene, qpos, o, d, t, g), -1)
        s = self.camera.size
        return t.reshape(s, s), g.reshape(s, s), n.reshape(s, s, 3)

    def render(self, qpos: jax.Array) -> jax.Array:
        """The uint8 RGB image ``(size, size, 3)`` of the agent at ``qpos``."""
        qpos = jnp.asarray(qpos, jnp.float32)
        o, d, t, g = self._hits(qpos)
        img = shade(self.scene, g, normals(self.scene, qpos, o, d, t, g))
        return img.reshape(self.shape)
