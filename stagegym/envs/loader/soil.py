"""The granular pile: a heightfield heap plus a pool of particles where the bucket cuts into it.

Why hybrid: a heap of free MuJoCo spheres costs ~330 physics steps/s at 500 spheres, while a heightfield
is nearly free but cannot be scooped by itself. So the heap at rest is a heightfield, and only the material
the bucket moves is particles:

* **cut**: where the bucket's floor is below the heap surface (under the floor and just ahead of the cutting
  edge), the heightfield is lowered to the floor and the removed volume becomes particles, spawned on a
  lattice inside the bucket where no other particle is (random spawns overlap and explode). Material that
  finds no room in the bucket goes back on the heap in front of the cutting edge.
* **resist**: the uncut face pushes back on the bucket with a passive earth pressure
  ``F = K_p * rho * g * d^2 * w / 2`` (face height ``d`` ahead of the edge, bucket width ``w``), and the
  heightfield itself pushes on any part of the bucket that is not cutting.
* **merge**: a particle that has come to rest outside the bucket is put back into the heightfield with a
  cone-shaped kernel (one cell would grow spikes); a particle that fell out of the bucket counts as spilled.
* **relax**: an angle-of-repose cellular automaton moves material downhill between neighbouring cells whose
  slope exceeds the repose angle, so a cut face slumps and a dumped load spreads as a heap does.

Mass is conserved exactly between heightfield, particles and the small pending volume of a cut that is not
spawned yet (tests check it). Everything here is physics state of the episode (heights, which particles are
active, which were carried, rest counters): :meth:`Soil.state` / :meth:`Soil.set_state` round-trip it
exactly, and the model fields it drives (``hfield_data``, collision flags and gravity compensation of the
particles) are derived from that state.

Limits: the heap is a height map (no overhangs or tunnels); soil strength is the repose angle plus the
passive-pressure resistance (no cohesion model beyond a higher repose angle for wet material); particles are
spheres of one size, each standing for the lattice-cell volume ``(2r)^3`` of bulk material.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

GRAVITY = 9.81
SINK = 0.05  #: the heightfield's zero level under the ground plane, m
OVERFLOW_RADIUS = 6  #: cells: the kernel that puts material the bucket has no room for back on the heap
FULL_PENDING = 2  #: particle volumes of cut material waiting for room that make the bucket full
FULL_RESISTANCE = 4.0  #: a full bucket pushes the face without taking material: that much more pressure
CREEP_SPEED = 0.05  #: m/s: the advance over which the face's resistance builds up
CLEARANCE = 0.04  #: m: the heap is cut this far below the bucket floor's underside
FACE_BAND = 0.2  #: m: the face height is read over this band beyond the cut ahead of the edge


@dataclass(frozen=True)
class _Footprint:
    """Where the bucket is over the heap in one soil update (cells of ``window`` = rows r0:r1, cols c0:c1)."""

    window: tuple[int, int, int, int]
    floor: np.ndarray  #: height of the floor's underside over each cell (>= 0)
    under: np.ndarray  #: cells under the bucket
    ahead: np.ndarray  #: cells just ahead of the cutting edge (cut with those under the bucket)
    front: np.ndarray  #: the uncut face beyond them
    pos: np.ndarray
    rot: np.ndarray

    def under_mask(self, shape: tuple[int, ...]) -> np.ndarray:
        mask = np.zeros(shape, dtype=bool)
        r0, r1, c0, c1 = self.window
        mask[r0:r1, c0:c1] = self.under
        return mask


@dataclass(frozen=True)
class SoilMaterial:
    """Bulk properties of the pile material (they differ by season)."""

    density: float  #: bulk density, kg/m^3
    repose_deg: float  #: angle of repose, degrees
    friction: float  #: particle friction coefficient
    passive_k: float  #: passive earth-pressure coefficient K_p of the cut face


@dataclass(frozen=True)
class BucketShape:
    """The bucket's interior in its body frame (x forward to the cutting edge, z up at a level bucket)."""

    body: str = "bucket"
    length: float = 0.62  #: back plate to cutting edge
    half_width: float = 0.585
    floor_z: float = -0.23  #: top of the floor plate
    bottom_z: float = -0.27  #: underside of the floor, the cutting plane
    top_z: float = 0.25
    heap_z: float = 0.4  #: load heaped above the rim still counts as in the bucket


@dataclass(frozen=True)
class SoilGrid:
    """Heightfield extent and resolution, and the particle pool."""

    half_x: float = 2.0
    half_y: float = 2.0
    cells: int = 51
    top: float = 2.0  #: highest surface the field shows, m
    particles: int = 96
    radius: float = 0.075
    lookahead: float = 0.12  #: cut this far ahead of the cutting edge
    rest_speed: float = 0.08  #: a particle slower than this is at rest (m/s)
    rest_updates: int = 3  #: ... for this many soil updates before it merges


class Soil:
    """The hybrid heap of one env: build it into a spec, bind it to the model, then :meth:`update` it."""

    def __init__(self, grid: SoilGrid, bucket: BucketShape, material: SoilMaterial) -> None:
        self.grid, self.bucket, self.material = grid, bucket, material
        n = grid.cells
        self.dx = 2 * grid.half_x / (n - 1)
        self.dy = 2 * grid.half_y / (n - 1)
        self.cell_area = self.dx * self.dy
        self.spacing = 2 * grid.radius + 0.004
        #: each particle stands for one lattice cell of bulk material
        self.particle_volume = (2 * grid.radius) ** 3
        self.particle_mass = self.particle_volume * material.density
        self.heights = np.zeros((n, n))
        self.centre = np.zeros(2)
        p = grid.particles
        self.active = np.zeros(p, dtype=bool)
        self.carried = np.zeros(p, dtype=bool)
        self.rest = np.zeros(p, dtype=np.int64)
        self.pending = 0.0  #: cut volume not yet spawned, m^3
        self.spilled_volume = 0.0
        #: cells changed since the heap last came to rest (rows r0:r1, cols c0:c1), or None
        self._dirty: tuple[int, int, int, int] | None = None
        #: bumped whenever the heights change, so renderers know to upload the field
        self.version = 0
        self._spots = self._spawn_lattice()

    # ---------------------------------------------------------------- model
    def add_to_spec(self, spec: mujoco.MjSpec, material: str) -> None:
        """Add the heightfield (asset ``pile``, geom ``pile``) and the particles ``grain_<i>``."""
        g = self.grid
        hf = spec.add_hfield(name="pile", nrow=g.cells, ncol=g.cells, size=[g.half_x, g.half_y, g.top, 0.2])
        hf.userdata = [0.0] * (g.cells * g.cells)
        # sunk SINK under the ground plane (see _write_heights), so empty cells are out of reach of anything
        # on the ground: a bucket or a wheel on the plane would otherwise touch dozens of prisms there
        spec.worldbody.add_geom(
            name="pile", type=mujoco.mjtGeom.mjGEOM_HFIELD, hfieldname="pile", pos=[0, 0, -SINK],
            contype=1, conaffinity=2, material=material, friction=[self.material.friction, 0.01, 0.001], condim=3,
        )
        for i in range(g.particles):
            body = spec.worldbody.add_body(name=f"grain_{i}", pos=self._park_pos(i), gravcomp=1.0)
            body.add_freejoint(name=f"grain_{i}")
            body.add_geom(
                name=f"grain_{i}", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[g.radius, 0, 0], mass=self.particle_mass,
                contype=0, conaffinity=0, condim=3, friction=[self.material.friction, 0.01, 0.001], material=material,
            )

    def _park_pos(self, i: int) -> list[float]:
        return [-40.0 + 0.5 * (i % 20), -40.0 + 0.5 * (i // 20), 1.0]

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        self.hfield_id = model.hfield("pile").id
        self.geom_id = model.geom("pile").id
        self._hf_adr = int(model.hfield_adr[self.hfield_id])
        self.bucket_id = model.body(self.bucket.body).id
        names = [f"grain_{i}" for i in range(self.grid.particles)]
        self.body_ids = np.array([model.body(n).id for n in names])
        self.grain_geoms = np.array([model.geom(n).id for n in names])
        self.qadr = np.array([model.joint(n).qposadr[0] for n in names])
        self.dadr = np.array([model.joint(n).dofadr[0] for n in names])
        # spheres roll forever on a rigid surface: damp their spin (far cheaper than rolling friction)
        for a in self.dadr:
            model.dof_damping[a + 3 : a + 6] = 0.3
        self._qidx = (self.qadr[:, None] + np.arange(3)).ravel()
        self._didx = (self.dadr[:, None] + np.arange(3)).ravel()

    def cell_xy(self) -> tuple[np.ndarray, np.ndarray]:
        """World x and y of every cell centre (arrays of shape ``(cells, cells)``, rows along y)."""
        g = self.grid
        xs = self.centre[0] + np.linspace(-g.half_x, g.half_x, g.cells)
        ys = self.centre[1] + np.linspace(-g.half_y, g.half_y, g.cells)
        return np.meshgrid(xs, ys)

    # ---------------------------------------------------------------- episode
    def reset(self, centre: np.ndarray, heights: np.ndarray) -> None:
        """Start an episode with the heap ``heights`` (metres, ``(cells, cells)``) centred at ``centre``."""
        self.centre = np.asarray(centre, dtype=np.float64).copy()
        self.model.geom_pos[self.geom_id, :2] = self.centre
        self.heights = np.maximum(np.asarray(heights, dtype=np.float64), 0.0).copy()
        self.active[:] = False
        self.carried[:] = False
        self.rest[:] = 0
        self.pending = 0.0
        self.spilled_volume = 0.0
        self._dirty = (0, self.grid.cells, 0, self.grid.cells)
        d = self.data
        for i in range(self.grid.particles):
            d.qpos[self.qadr[i] : self.qadr[i] + 7] = [*self._park_pos(i), 1.0, 0.0, 0.0, 0.0]
            d.qvel[self.dadr[i] : self.dadr[i] + 6] = 0.0
        d.xfrc_applied[self.bucket_id] = 0.0
        self._apply_flags()
        self._write_heights()

    def _apply_flags(self) -> None:
        """Collision and gravity of each particle follow whether it is active (derived from the state)."""
        m = self.model
        on = self.active.astype(np.int32)
        m.geom_contype[self.grain_geoms] = on
        m.geom_conaffinity[self.grain_geoms] = 3 * on
        m.body_contype[self.body_ids] = on
        m.body_conaffinity[self.body_ids] = 3 * on
        m.body_gravcomp[self.body_ids] = 1.0 - on

    def _write_heights(self) -> None:
        n = self.grid.cells * self.grid.cells
        # The field is sunk SINK below the ground: a cell of height h shows at h for h >= SINK and at 2h - SINK
        # below that, so the heap's edge stays continuous and empty cells lie SINK under the plane. (Layers
        # thinner than SINK are hidden under the ground in collisions and images; the heights keep the true
        # volume either way, as they do above ``top``.)
        h = self.heights
        shown = np.where(h >= SINK, h + SINK, 2.0 * h)
        self.model.hfield_data[self._hf_adr : self._hf_adr + n] = np.minimum(shown / self.grid.top, 1.0).ravel()
        self.version += 1

    # ---------------------------------------------------------------- state
    def state_size(self) -> int:
        return self.grid.cells**2 + 3 * self.grid.particles + 8

    def state(self) -> np.ndarray:
        return np.concatenate(
            [
                self.heights.ravel(),
                self.active.astype(np.float64),
                self.carried.astype(np.float64),
                self.rest.astype(np.float64),
                [self.pending, self.spilled_volume, *self.centre],
                self._dirty if self._dirty is not None else (-1, -1, -1, -1),
            ]
        )

    def set_state(self, state: np.ndarray) -> None:
        n, p = self.grid.cells, self.grid.particles
        c = n * n
        self.heights = np.array(state[:c], dtype=np.float64).reshape(n, n)
        self.active = state[c : c + p] > 0.5
        self.carried = state[c + p : c + 2 * p] > 0.5
        self.rest = np.rint(state[c + 2 * p : c + 3 * p]).astype(np.int64)
        self.pending, self.spilled_volume = float(state[c + 3 * p]), float(state[c + 3 * p + 1])
        self.centre = np.array(state[c + 3 * p + 2 : c + 3 * p + 4], dtype=np.float64)
        dirty = [int(round(v)) for v in state[c + 3 * p + 4 : c + 3 * p + 8]]
        self._dirty = None if dirty[0] < 0 else (dirty[0], dirty[1], dirty[2], dirty[3])
        self.model.geom_pos[self.geom_id, :2] = self.centre
        self._apply_flags()
        self._write_heights()

    # ---------------------------------------------------------------- measures
    def heap_volume(self) -> float:
        return float(self.heights.sum() * self.cell_area)

    def total_volume(self) -> float:
        """Heap + active particles + pending cut: constant over an episode (mass conservation)."""
        return self.heap_volume() + float(self.active.sum()) * self.particle_volume + self.pending

    def in_bucket(self) -> np.ndarray:
        """Which particles are active and inside the bucket (heaped load above the rim included)."""
        if not self.active.any():
            return np.zeros(self.grid.particles, dtype=bool)
        b = self.bucket
        d = self.data
        rot = d.xmat[self.bucket_id].reshape(3, 3)
        local = (d.xpos[self.body_ids] - d.xpos[self.bucket_id]) @ rot
        inside = (
            (local[:, 0] > -0.02)
            & (local[:, 0] < b.length + 0.03)
            & (np.abs(local[:, 1]) < b.half_width + 0.02)
            & (local[:, 2] > b.bottom_z)
            & (local[:, 2] < b.heap_z)
        )
        return inside & self.active

    def bucket_mass(self) -> float:
        """Mass of material in the bucket, kg (from particle positions in the simulation)."""
        return float(self.in_bucket().sum()) * self.particle_mass

    def spilled_mass(self) -> float:
        """Mass of material that was in the bucket and fell out and came to rest, kg."""
        return self.spilled_volume * self.material.density

    def surface_at(self, xy: np.ndarray) -> float:
        """Heap surface height (m above the ground) at a world point, bilinear in the cells."""
        g = self.grid
        fx = (float(xy[0]) - self.centre[0] + g.half_x) / self.dx
        fy = (float(xy[1]) - self.centre[1] + g.half_y) / self.dy
        if not (0.0 <= fx <= g.cells - 1 and 0.0 <= fy <= g.cells - 1):
            return 0.0
        c0, r0 = min(int(fx), g.cells - 2), min(int(fy), g.cells - 2)
        tx, ty = fx - c0, fy - r0
        h = self.heights
        return float(
            (1 - ty) * ((1 - tx) * h[r0, c0] + tx * h[r0, c0 + 1]) + ty * ((1 - tx) * h[r0 + 1, c0] + tx * h[r0 + 1, c0 + 1])
        )

    # ---------------------------------------------------------------- update
    def update(self) -> None:
        """One soil update: merge resting particles, relax the heap, cut under and ahead of the bucket, spawn.

        The bucket is a wall to the heap: slumping material never flows into the cells under it, and whatever is
        under its floor and just ahead of its edge is cut (a cell rising into the floor, or the steep slope of an
        uncut face at its edge, would kick the machine with the energy stored in the contact). The face resists
        with its passive pressure, FULL_RESISTANCE times more on a full bucket (cut volume still waiting for
        room: the face is pushed without material entering), so a full bucket stalls; what it cuts meanwhile
        goes back on the heap ahead of it.
        """
        foot = self._footprint()
        changed = self._merge()
        changed |= self._relax(blocked=None if foot is None else foot.under_mask(self.heights.shape))
        self.data.xfrc_applied[self.bucket_id, :3] = 0.0
        if foot is not None:
            full = self.pending >= FULL_PENDING * self.particle_volume
            self._resist(foot, full)
            changed |= self._cut(foot)
        changed |= self._spawn()
        if changed:
            self._write_heights()

    def _bucket_frame(self) -> tuple[np.ndarray, np.ndarray]:
        d = self.data
        return d.xpos[self.bucket_id].copy(), d.xmat[self.bucket_id].reshape(3, 3).copy()

    def _footprint(self) -> _Footprint | None:
        """The cells under the bucket (one cell beyond its plates all round) and just ahead of its cutting edge,
        with the height of its floor's underside over each; None when the bucket is far from level."""
        b, g = self.bucket, self.grid
        pos, rot = self._bucket_frame()
        normal = rot[:, 2]
        if normal[2] < 0.3:  # dumping or fully curled: the floor faces away from the heap
            return None
        # one cell beyond the plates all round: the field between a cut and an uncut sample is a slope a
        # cell wide, which the floor's edges and the side plates would otherwise plough into
        margin = max(self.dx, self.dy)
        wide = b.half_width + 0.03 + margin
        corners = np.array([[x, y, b.bottom_z] for x in (-margin, b.length + g.lookahead + FACE_BAND) for y in (-wide, wide)])
        world = pos + corners @ rot.T
        lo, hi = world[:, :2].min(axis=0), world[:, :2].max(axis=0)
        c0 = max(int(math.floor((lo[0] - self.centre[0] + g.half_x) / self.dx)), 0)
        c1 = min(int(math.ceil((hi[0] - self.centre[0] + g.half_x) / self.dx)), g.cells - 1)
        r0 = max(int(math.floor((lo[1] - self.centre[1] + g.half_y) / self.dy)), 0)
        r1 = min(int(math.ceil((hi[1] - self.centre[1] + g.half_y) / self.dy)), g.cells - 1)
        if c0 > c1 or r0 > r1:
            return None
        xs = self.centre[0] - g.half_x + self.dx * np.arange(c0, c1 + 1)
        ys = self.centre[1] - g.half_y + self.dy * np.arange(r0, r1 + 1)
        gx, gy = np.meshgrid(xs, ys)
        origin = pos + rot @ np.array([0.0, 0.0, b.bottom_z])
        plane = origin[2] - (normal[0] * (gx - origin[0]) + normal[1] * (gy - origin[1])) / normal[2]
        rel = np.stack([gx - pos[0], gy - pos[1], plane - pos[2]], axis=-1) @ rot
        across = np.abs(rel[..., 1]) <= wide
        under = across & (rel[..., 0] >= -margin) & (rel[..., 0] <= b.length)
        ahead = across & (rel[..., 0] > b.length) & (rel[..., 0] <= b.length + g.lookahead)
        front = across & (rel[..., 0] > b.length + g.lookahead) & (rel[..., 0] <= b.length + g.lookahead + FACE_BAND)
        # cut CLEARANCE below the floor: the bucket sinking a little as the machine pitches must not press into
        # the field (the floor's underside is cut, not touched)
        return _Footprint((r0, r1 + 1, c0, c1 + 1), np.maximum(plane - CLEARANCE, 0.0), under, ahead, front, pos, rot)

    def _resist(self, foot: _Footprint, full: bool) -> None:
        """Passive earth pressure of the face ahead of the cutting edge on an advancing bucket."""
        b = self.bucket
        r0, r1, c0, c1 = foot.window
        excess = np.where(foot.front, np.maximum(self.heights[r0:r1, c0:c1] - foot.floor, 0.0), 0.0)
        face = float(excess.max(initial=0.0))
        if face <= 0.02:
            return
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_BODY, self.bucket_id, vel, 0)
        v = vel[3:5]
        speed = float(np.hypot(*v))
        forward = foot.rot[:2, 0] / max(float(np.hypot(*foot.rot[:2, 0])), 1e-9)
        advance = float(v @ forward)
        if speed > 1e-6 and advance > 0.0:
            m = self.material
            k = m.passive_k * (FULL_RESISTANCE if full else 1.0)
            force = 0.5 * k * m.density * GRAVITY * min(face, 1.0) ** 2 * 2 * b.half_width
            # a reaction, not a push: it fades in with the advance (a bucket at rest feels none, so it can
            # never drive the machine back) and a pressure stronger than the traction leaves a slow creep
            force *= math.tanh(advance / CREEP_SPEED)
            self.data.xfrc_applied[self.bucket_id, :2] = -force * v / speed

    def _cut(self, foot: _Footprint) -> bool:
        """Lower the heap under the floor and just ahead of the cutting edge to the floor's underside (less
        CLEARANCE); the volume is pending until it is spawned as particles."""
        r0, r1, c0, c1 = foot.window
        window = self.heights[r0:r1, c0:c1]
        excess = np.where(foot.under | foot.ahead, np.maximum(window - foot.floor, 0.0), 0.0)
        volume = float(excess.sum() * self.cell_area)
        if volume <= 0.0:
            return False
        window -= excess
        self.pending += volume
        self._mark(r0, r1, c0, c1)
        return True

    def _spawn_lattice(self) -> np.ndarray:
        """Spawn points in the bucket frame: bottom layer first, back to front."""
        b, s, r = self.bucket, self.spacing, self.grid.radius
        xs = np.arange(0.02 + r + 0.005, b.length - r + 1e-9, s)
        ys = np.arange(-b.half_width + r + 0.005, b.half_width - r + 1e-9, s)
        ys = ys + (b.half_width - r - 0.005 - ys[-1]) / 2  # centred across the bucket
        zs = np.arange(b.floor_z + r + 0.005, b.top_z + 1e-9, s)
        return np.array([[x, y, z] for z in zs for x in xs for y in ys])

    def _spawn(self) -> bool:
        """Turn pending cut volume into particles in the bucket; True if the heap changed (overflow put back)."""
        if self.pending < self.particle_volume:
            return False
        free = np.flatnonzero(~self.active)
        pos, rot = self._bucket_frame()
        spots = pos + self._spots @ rot.T
        d = self.data
        if self.active.any():
            act = d.qpos[(self.qadr[self.active][:, None] + np.arange(3))]
            gap = np.linalg.norm(spots[:, None, :] - act[None, :, :], axis=-1).min(axis=1)
            open_spots = spots[gap > self.spacing * 0.98]
        else:
            open_spots = spots
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(self.model, d, mujoco.mjtObj.mjOBJ_BODY, self.bucket_id, vel, 0)
        n = int(min(self.pending // self.particle_volume, len(free), len(open_spots)))
        for k in range(n):
            i = free[k]
            d.qpos[self.qadr[i] : self.qadr[i] + 7] = [*open_spots[k], 1.0, 0.0, 0.0, 0.0]
            d.qvel[self.dadr[i] : self.dadr[i] + 6] = [*vel[3:], 0.0, 0.0, 0.0]
            self.active[i] = True
            self.carried[i] = False
            self.rest[i] = 0
        self.pending -= n * self.particle_volume
        if n:
            self._apply_flags()
        extra = self.pending - FULL_PENDING * self.particle_volume
        if extra > 1e-12:
            # no room: what the bucket cannot take goes back on the heap in front of the cutting edge (far enough
            # ahead that the kernel stays clear of the cut footprint); the bucket stays full and stops cutting
            ahead = self.bucket.length + self.grid.lookahead + (OVERFLOW_RADIUS + 1) * max(self.dx, self.dy)
            lip = pos + rot @ np.array([ahead, 0.0, 0.0])
            self._deposit(lip[:2], extra, radius=OVERFLOW_RADIUS)
            self.pending -= extra
            return True
        return False

    def _merge(self) -> bool:
        if not self.active.any():
            return False
        d = self.data
        inside = self.in_bucket()
        self.carried |= inside
        idx = np.flatnonzero(self.active)
        speed = np.linalg.norm(d.qvel[self.dadr[idx][:, None] + np.arange(3)], axis=1)
        still = speed < self.grid.rest_speed
        self.rest[idx] = np.where(still & ~inside[idx], self.rest[idx] + 1, 0)
        z = d.qpos[self.qadr[idx] + 2]
        done = idx[(self.rest[idx] >= self.grid.rest_updates) | (z < -0.5)]
        if done.size == 0:
            return False
        for i in done:
            xy = d.qpos[self.qadr[i] : self.qadr[i] + 2].copy()
            self._deposit(xy, self.particle_volume, radius=2)
            if self.carried[i]:
                self.spilled_volume += self.particle_volume
            d.qpos[self.qadr[i] : self.qadr[i] + 7] = [*self._park_pos(int(i)), 1.0, 0.0, 0.0, 0.0]
            d.qvel[self.dadr[i] : self.dadr[i] + 6] = 0.0
            self.active[i] = False
            self.carried[i] = False
            self.rest[i] = 0
        self._apply_flags()
        return True

    def _deposit(self, xy: np.ndarray, volume: float, radius: int) -> None:
        """Add ``volume`` to the heap around ``xy`` with a cone kernel (clamped into the grid, so none is lost)."""
        g = self.grid
        c = int(round((float(xy[0]) - self.centre[0] + g.half_x) / self.dx))
        r = int(round((float(xy[1]) - self.centre[1] + g.half_y) / self.dy))
        c = min(max(c, radius), g.cells - 1 - radius)
        r = min(max(r, radius), g.cells - 1 - radius)
        k = np.arange(-radius, radius + 1)
        dist = np.hypot(*np.meshgrid(k, k))
        w = np.maximum(0.0, 1.0 - dist / (radius + 1))
        w /= w.sum()
        self.heights[r - radius : r + radius + 1, c - radius : c + radius + 1] += w * (volume / self.cell_area)
        self._mark(r - radius, r + radius + 1, c - radius, c + radius + 1)

    def _mark(self, r0: int, r1: int, c0: int, c1: int) -> None:
        """Cells [r0:r1, c0:c1] changed: the next relaxation looks at them (and as far as material can flow)."""
        if self._dirty is None:
            self._dirty = (r0, r1, c0, c1)
        else:
            a = self._dirty
            self._dirty = (min(a[0], r0), max(a[1], r1), min(a[2], c0), max(a[3], c1))

    def _relax(self, blocked: np.ndarray | None = None, max_passes: int = 8, tolerance: float = 0.02) -> bool:
        """Angle-of-repose cellular automaton: each pass moves a quarter of every over-steep step downhill
        (a quarter: a cell has four neighbours), until no step is more than ``tolerance`` over the repose slope.
        Nothing flows into a ``blocked`` cell (the bucket holds the heap back there).

        Only the cells changed since the heap last came to rest, and as far around them as material can flow
        in ``max_passes`` passes, are looked at: the rest of the heap is at rest and stays so.
        """
        if self._dirty is None:
            return False
        n = self.grid.cells
        r0, r1, c0, c1 = self._dirty
        r0, c0 = max(r0 - max_passes, 0), max(c0 - max_passes, 0)
        r1, c1 = min(r1 + max_passes, n), min(c1 + max_passes, n)
        h = self.heights[r0:r1, c0:c1]  # a view: transfers inside it conserve the volume
        held = None if blocked is None else blocked[r0:r1, c0:c1]
        before = h.copy()
        slope_x = math.tan(math.radians(self.material.repose_deg)) * self.dx
        slope_y = math.tan(math.radians(self.material.repose_deg)) * self.dy
        steep = False
        for _ in range(max_passes):
            steep = False
            for axis, limit in ((1, slope_x), (0, slope_y)):
                diff = np.diff(h, axis=axis)  # h[i+1] - h[i]
                over = np.abs(diff) - limit
                mask = over > 1e-6
                if not mask.any():
                    continue
                flow = np.where(mask, 0.25 * over * np.sign(diff), 0.0)  # > 0: from i+1 to i
                if held is not None:
                    lower = held[:, :-1] if axis == 1 else held[:-1, :]
                    upper = held[:, 1:] if axis == 1 else held[1:, :]
                    flow = np.where((flow > 0) & lower | (flow < 0) & upper, 0.0, flow)
                steep |= bool((np.abs(flow) > 0.25 * tolerance).any())
                if axis == 1:
                    h[:, :-1] += flow
                    h[:, 1:] -= flow
                else:
                    h[:-1, :] += flow
                    h[1:, :] -= flow
            if not steep:
                break
        moved = np.abs(h - before) > 1e-12
        if steep and moved.any():
            rows, cols = np.flatnonzero(moved.any(axis=1)), np.flatnonzero(moved.any(axis=0))
            self._dirty = (r0 + int(rows[0]), r0 + int(rows[-1]) + 1, c0 + int(cols[0]), c0 + int(cols[-1]) + 1)
        else:
            self._dirty = None
        return bool(moved.any())
