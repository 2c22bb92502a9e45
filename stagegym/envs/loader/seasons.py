"""Season looks and materials of the pile-loading site: summer, autumn, winter.

A season sets what the camera sees (ground and pile textures, the colour of the material the bucket digs
out, sun, ambient light and sky) and what the material is (density, repose angle, friction, ground grip).
The seasons are as different as outdoor test sites are over a year: dry sandy gravel on a green-brown field
under a high sun; wet, dark, shiny soil on a muddy field under an overcast sky; snow on the ground and on
the heap (the dug material inside is dark) under a low, weak, blue winter sun. Within a season each episode
draws the sun's direction and strength and a tint of the textures, so no two episodes look the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from stagegym.envs.loader.soil import SoilMaterial

SEASONS: tuple[str, ...] = ("summer", "autumn", "winter")


@dataclass(frozen=True)
class Texture:
    """A procedural (builtin) MuJoCo texture: a base colour with random marks."""

    rgb1: tuple[float, float, float]
    mark: tuple[float, float, float]
    random: float
    specular: float = 0.1
    shininess: float = 0.1
    repeat: float = 6.0


@dataclass(frozen=True)
class Season:
    name: str
    ground: Texture
    heap: Texture  #: the heap's surface
    dug: Texture  #: the material the bucket digs out (the particles)
    sky: tuple[tuple[float, float, float], tuple[float, float, float]]
    sun_diffuse: float
    sun_tint: tuple[float, float, float]
    ambient: float
    sun_elevation_deg: tuple[float, float]  #: range drawn per episode
    material: SoilMaterial
    ground_friction: float


SUMMER = Season(
    "summer",
    ground=Texture((0.36, 0.42, 0.2), (0.45, 0.38, 0.24), 0.35, repeat=14),
    heap=Texture((0.62, 0.56, 0.46), (0.42, 0.38, 0.33), 0.45, repeat=5),
    dug=Texture((0.58, 0.52, 0.42), (0.4, 0.36, 0.3), 0.4, repeat=1),
    sky=((0.45, 0.65, 0.92), (0.82, 0.9, 1.0)),
    sun_diffuse=0.9,
    sun_tint=(1.0, 0.97, 0.9),
    ambient=0.35,
    sun_elevation_deg=(40.0, 65.0),
    material=SoilMaterial(density=1500.0, repose_deg=38.0, friction=0.8, passive_k=1.0),
    ground_friction=0.9,
)
AUTUMN = Season(
    "autumn",
    ground=Texture((0.24, 0.19, 0.13), (0.5, 0.3, 0.08), 0.25, specular=0.35, shininess=0.5, repeat=14),
    heap=Texture((0.2, 0.15, 0.11), (0.12, 0.09, 0.07), 0.4, specular=0.5, shininess=0.7, repeat=5),
    dug=Texture((0.17, 0.13, 0.1), (0.1, 0.08, 0.06), 0.35, specular=0.5, shininess=0.7, repeat=1),
    sky=((0.55, 0.57, 0.6), (0.72, 0.73, 0.75)),
    sun_diffuse=0.5,
    sun_tint=(0.95, 0.95, 1.0),
    ambient=0.38,
    sun_elevation_deg=(25.0, 50.0),
    # wet: heavier, lower repose angle (28.7-36 deg at 8-20 % moisture), slicker ground
    material=SoilMaterial(density=1800.0, repose_deg=33.0, friction=0.6, passive_k=0.9),
    ground_friction=0.7,
)
WINTER = Season(
    "winter",
    ground=Texture((0.9, 0.92, 0.95), (0.7, 0.74, 0.8), 0.2, specular=0.3, shininess=0.3, repeat=14),
    heap=Texture((0.86, 0.88, 0.92), (0.35, 0.33, 0.32), 0.22, specular=0.3, shininess=0.3, repeat=5),
    dug=Texture((0.3, 0.27, 0.24), (0.5, 0.5, 0.52), 0.3, repeat=1),
    sky=((0.62, 0.68, 0.78), (0.86, 0.88, 0.92)),
    sun_diffuse=0.42,
    sun_tint=(0.85, 0.9, 1.0),
    ambient=0.16,
    sun_elevation_deg=(6.0, 14.0),
    # frozen lumps hold a steeper face; snow and ice under the tyres
    material=SoilMaterial(density=1600.0, repose_deg=42.0, friction=0.9, passive_k=1.3),
    ground_friction=0.45,
)
SEASON_BY_NAME: dict[str, Season] = {s.name: s for s in (SUMMER, AUTUMN, WINTER)}


def season(name: str) -> Season:
    if name not in SEASON_BY_NAME:
        raise ValueError(f"season={name!r} is not one of {SEASONS}.")
    return SEASON_BY_NAME[name]


def add_looks(spec: mujoco.MjSpec, s: Season) -> None:
    """Add the season's textures and materials (``ground``, ``heap``, ``dug``) and sky to the spec."""
    for name, tex in (("ground", s.ground), ("heap", s.heap), ("dug", s.dug)):
        spec.add_texture(
            name=f"{name}_tex", type=mujoco.mjtTexture.mjTEXTURE_2D, builtin=mujoco.mjtBuiltin.mjBUILTIN_FLAT,
            rgb1=list(tex.rgb1), rgb2=list(tex.rgb1), mark=mujoco.mjtMark.mjMARK_RANDOM, markrgb=list(tex.mark),
            random=tex.random, width=256, height=256,
        )
        mat = spec.add_material(name=name, texrepeat=[tex.repeat, tex.repeat], specular=tex.specular, shininess=tex.shininess)
        mat.textures[mujoco.mjtTextureRole.mjTEXROLE_RGB] = f"{name}_tex"
    spec.add_texture(
        name="sky", type=mujoco.mjtTexture.mjTEXTURE_SKYBOX, builtin=mujoco.mjtBuiltin.mjBUILTIN_GRADIENT,
        rgb1=list(s.sky[0]), rgb2=list(s.sky[1]), width=256, height=256,
    )


#: per-episode look, as draws independent of the season: sun elevation within the season's range (0-1),
#: sun azimuth (rad), sun strength factor, heap, ground and dug tints (3 each). The season turns them into
#: light and colours, so a state restored into another season's env is lit as that season.
LOOK_SIZE = 12


def draw_look(rng: np.random.Generator) -> np.ndarray:
    """The random part of an episode's look (stored in the env state)."""
    return np.concatenate([[rng.uniform(0.0, 1.0), rng.uniform(-np.pi, np.pi), rng.uniform(0.85, 1.15)], rng.uniform(0.9, 1.1, size=9)])


def apply_look(model: mujoco.MjModel, look: np.ndarray, s: Season) -> None:
    """Write an episode's look in season ``s`` into the model (light and material colours; textures stay)."""
    lo, hi = s.sun_elevation_deg
    elevation = np.radians(lo + float(look[0]) * (hi - lo))
    azimuth = float(look[1])
    sun = model.light("sun").id
    model.light_dir[sun] = -np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])
    model.light_diffuse[sun] = s.sun_diffuse * float(look[2]) * np.array(s.sun_tint)
    model.light_ambient[sun] = s.ambient
    for k, name in enumerate(("heap", "ground", "dug")):
        model.mat_rgba[model.material(name).id, :3] = look[3 + 3 * k : 6 + 3 * k]
