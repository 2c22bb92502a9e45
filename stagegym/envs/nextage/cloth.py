"""The cloth: a flexcomp grid on the table, its types (trained and untrained), per-episode draws and measures.

The grid keeps one resolution (:data:`GRID` x :data:`GRID` vertices, one body with three slide joints each)
so that every cloth type has the same state size; a type's size is given to the compiled model at reset by
scaling the rest lengths of its edges (``model.flexedge_length0``, which the edge constraints read at every
step) and laying the vertices out at that size. Mass, friction, stretch stiffness (the edge constraints'
time constant), damping and colour are model fields too, set the same way. All of it is drawn per episode
and stored as :data:`DRAW_SIZE` numbers in the env's state, so a restored state has the same cloth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

GRID = 11  #: vertices per side (see the README: 11 x 11 folds cleanly and keeps the speed goal)
BASE_SPACING = 0.036  #: vertex spacing of the compiled grid, m (a 0.36 m square before scaling)
RADIUS = 0.003  #: collision radius of the cloth's vertices and edges, m
SHEET_Z = 0.84  #: height of the table's grass sheet, m
CENTRE = np.array([0.30, 0.0])  #: nominal centre of the cloth on the table, m


@dataclass(frozen=True)
class ClothType:
    """A kind of cloth: nominal size (m), mass (kg), friction, stretch time constant (s), edge damping, colour."""

    name: str
    size: tuple[float, float]
    mass: float
    friction: float
    stiffness: float
    damping: float
    rgb: tuple[float, float, float]


#: The paper's six cloth types A-F: the first three are the "trained" ones demonstrations are recorded on,
#: the last three are held out ("untrained"), with sizes, weights and colours outside the trained ones.
TYPES: tuple[ClothType, ...] = (
    ClothType("A", (0.30, 0.30), 0.05, 0.9, 0.010, 0.004, (0.80, 0.15, 0.15)),  # thin red square
    ClothType("B", (0.32, 0.28), 0.08, 1.0, 0.008, 0.006, (0.20, 0.35, 0.75)),  # blue rectangle
    ClothType("C", (0.28, 0.32), 0.06, 1.1, 0.012, 0.005, (0.90, 0.80, 0.25)),  # yellow, long side across
    ClothType("D", (0.26, 0.26), 0.04, 0.8, 0.015, 0.003, (0.85, 0.85, 0.85)),  # small, stretchy, white
    ClothType("E", (0.34, 0.30), 0.10, 1.2, 0.006, 0.008, (0.25, 0.55, 0.30)),  # big, heavy, green
    ClothType("F", (0.30, 0.30), 0.07, 0.7, 0.010, 0.004, (0.55, 0.30, 0.60)),  # slippery purple
)
TRAINED: tuple[str, ...] = ("A", "B", "C")
UNTRAINED: tuple[str, ...] = ("D", "E", "F")
CLOTH_SETS: dict[str, tuple[str, ...]] = {"trained": TRAINED, "untrained": UNTRAINED, "all": TRAINED + UNTRAINED}
#: the draws of an episode: type index, size x/y, yaw, centre x/y, colour tint r/g/b
DRAW_SIZE = 9


def cloth_choices(cloth: str) -> tuple[str, ...]:
    """The type names ``cloth`` stands for: ``"trained"``, ``"untrained"``, ``"all"`` or one type's letter."""
    if cloth in CLOTH_SETS:
        return CLOTH_SETS[cloth]
    if cloth in {t.name for t in TYPES}:
        return (cloth,)
    raise ValueError(f"cloth={cloth!r} is not one of {sorted(CLOTH_SETS)} or a type letter {[t.name for t in TYPES]}.")


def add_cloth(spec: mujoco.MjSpec) -> None:
    """Add the cloth (a flexcomp grid, edge constraints, no self-collision) to the cell's spec."""
    n = GRID
    flex = spec.worldbody.make_flex(
        "cloth", type="grid", dim=2, dof="full", count=[n, n, 1], spacing=[BASE_SPACING] * 3,
        radius=RADIUS, mass=0.06, equality=1, pos=[float(CENTRE[0]), float(CENTRE[1]), SHEET_Z + RADIUS],
    )
    # contype 2 meets the sheet (conaffinity 2); conaffinity 5 lets the fingertips (contype 4) touch it
    flex.contype, flex.conaffinity, flex.condim = 2, 5, 3
    flex.selfcollide = mujoco.mjtFlexSelf.mjFLEXSELF_NONE
    flex.edgedamping = 0.005
    flex.rgba = [0.8, 0.2, 0.2, 1.0]
    for body in spec.bodies:  # name the vertices' slide joints (flexcomp leaves them unnamed)
        if body.name.startswith("cloth_"):
            for joint, axis in zip(body.joints, "xyz"):
                joint.name = f"{body.name}_{axis}"


class Cloth:
    """Reads and lays out the cloth of a compiled model (bound with :meth:`bind`)."""

    def bind(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        self.model, self.data = model, data
        f = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_FLEX, "cloth")
        self.flex = f
        nv = int(model.flex_vertnum[f])
        if nv != GRID * GRID:
            raise RuntimeError(f"the cloth has {nv} vertices, expected {GRID * GRID}")
        self.vert_bodies = model.flex_vertbodyid[model.flex_vertadr[f] : model.flex_vertadr[f] + nv].copy()
        adr = model.body_jntadr[self.vert_bodies]
        self.qadr = model.jnt_qposadr[adr]  # each vertex body's first slide joint (x, y, z follow)
        self.body_pos0 = model.body_pos[self.vert_bodies].copy()
        # rest layout on a unit grid (i along x, j along y), centred: the corners are (+-0.5, +-0.5)
        idx = np.arange(nv)
        self.grid = np.stack([idx // GRID, idx % GRID], axis=1) / (GRID - 1) - 0.5
        self.corners = np.array([0, GRID - 1, nv - GRID, nv - 1])  # (-,-), (-,+), (+,-), (+,+) in grid coordinates
        edges = model.flex_edge[model.flex_edgeadr[f] : model.flex_edgeadr[f] + model.flex_edgenum[f]]
        self.edges = edges.copy()
        i, j = np.meshgrid(np.arange(GRID - 1), np.arange(GRID - 1), indexing="ij")
        q = (i * GRID + j).ravel()  # each grid cell's first vertex: the cell is (q, q+1, q+GRID+1, q+GRID)
        self.triangles = np.concatenate([np.stack([q, q + 1, q + GRID + 1], 1), np.stack([q, q + GRID + 1, q + GRID], 1)])
        self.eq = int(np.flatnonzero((model.eq_type == mujoco.mjtEq.mjEQ_FLEX) & (model.eq_obj1id == f))[0])
        self.dofs = model.jnt_dofadr[adr][:, None] + np.arange(3)  # each vertex's x, y, z velocity

    # ---------------------------------------------------------------- per-episode draws
    @staticmethod
    def draw(rng: np.random.Generator, choices: tuple[str, ...]) -> np.ndarray:
        """An episode's cloth (:data:`DRAW_SIZE` numbers): a type from ``choices``, its size +-5 %, a yaw of
        +-15 deg, a centre shifted up to 4 cm, a colour tint."""
        names = [t.name for t in TYPES]
        k = names.index(str(rng.choice(list(choices))))
        size = np.asarray(TYPES[k].size) * rng.uniform(0.95, 1.05, 2)
        yaw = rng.uniform(-1, 1) * math.radians(15)
        shift = rng.uniform(-0.04, 0.04, 2)
        tint = rng.uniform(-0.08, 0.08, 3)
        return np.concatenate([[k], size, [yaw], CENTRE + shift, tint])

    def apply(self, draw: np.ndarray) -> None:
        """Give the model the cloth of ``draw``: rest lengths, mass, friction, stiffness, damping, colour."""
        m = self.model
        t = TYPES[int(round(draw[0]))]
        rest = self.grid * np.asarray(draw[1:3])
        a, b = self.edges[:, 0], self.edges[:, 1]
        m.flexedge_length0[m.flex_edgeadr[self.flex] : m.flex_edgeadr[self.flex] + len(self.edges)] = np.linalg.norm(rest[a] - rest[b], axis=1)
        m.body_mass[self.vert_bodies] = t.mass / len(self.vert_bodies)
        m.flex_friction[self.flex, 0] = t.friction
        m.flex_edgedamping[self.flex] = t.damping
        m.eq_solref[self.eq] = [t.stiffness, 1.0]
        m.flex_rgba[self.flex, :3] = np.clip(np.asarray(t.rgb) + draw[6:9], 0.0, 1.0)

    def lay_flat(self, draw: np.ndarray) -> None:
        """Lay the cloth of ``draw`` flat on the sheet, at rest (after :meth:`apply`)."""
        yaw = float(draw[3])
        c, s = math.cos(yaw), math.sin(yaw)
        local = self.grid * np.asarray(draw[1:3])
        xy = np.asarray(draw[4:6]) + local @ np.array([[c, s], [-s, c]])
        self.place(np.column_stack([xy, np.full(len(xy), SHEET_Z + RADIUS)]))

    def place(self, positions: np.ndarray) -> None:
        """Put the vertices at ``positions`` (world, (GRID^2, 3)), at rest (positions current after mj_forward)."""
        self.data.qpos[self.qadr[:, None] + np.arange(3)] = positions - self.body_pos0
        self.data.qvel[self.dofs] = 0.0

    # ---------------------------------------------------------------- readings
    def element(self, elem: int) -> list[int]:
        """The three vertices (cloth indices) of triangle ``elem``."""
        m, f = self.model, self.flex
        adr = int(m.flex_elemdataadr[f]) + 3 * int(elem)
        return [int(v) for v in m.flex_elem[adr : adr + 3]]

    def vertices(self) -> np.ndarray:
        """World positions of the vertices, (GRID^2, 3) (current after mj_forward / a step)."""
        return self.data.xpos[self.vert_bodies]

    def corner_positions(self) -> np.ndarray:
        """The four corners, (4, 3), in grid order (-,-), (-,+), (+,-), (+,+); corner ``i``'s diagonal opposite is ``3 - i``."""
        return self.data.xpos[self.vert_bodies[self.corners]]

    def footprint(self, cell: float = 0.01) -> float:
        """The cloth's area seen from above, m^2: its triangles' top-down projections rasterised on a ``cell``-metre
        grid, a cell counting when its centre is inside one (as a renderer counts pixels; the tests check it
        against the top camera's segmentation render). A fold halves it."""
        v = self.vertices()[:, :2] / cell - 0.5  # cell centres fall on integer coordinates
        tri = v[self.triangles]  # (n, 3, 2)
        lo = np.floor(tri.min(axis=1)).astype(np.int64) + 1
        hi = np.floor(tri.max(axis=1)).astype(np.int64)
        k = int(max(1, (hi - lo).max() + 1))
        off = np.stack(np.meshgrid(np.arange(k), np.arange(k), indexing="ij"), axis=-1).reshape(-1, 2)
        pts = lo[:, None, :] + off[None]  # (n, k^2, 2) candidate cell centres per triangle
        a, b, c = tri[:, 0, None], tri[:, 1, None], tri[:, 2, None]

        def side(p0: np.ndarray, p1: np.ndarray) -> np.ndarray:
            return (p1[..., 0] - p0[..., 0]) * (pts[..., 1] - p0[..., 1]) - (p1[..., 1] - p0[..., 1]) * (pts[..., 0] - p0[..., 0])

        s0, s1, s2 = side(a, b), side(b, c), side(c, a)
        inside = ((s0 >= 0) & (s1 >= 0) & (s2 >= 0)) | ((s0 <= 0) & (s1 <= 0) & (s2 <= 0))
        inside &= (pts <= hi[:, None, :]).all(axis=-1)
        hit = pts[inside]
        return float(len(np.unique(hit[:, 0] * (1 << 21) + hit[:, 1])) * cell * cell)
