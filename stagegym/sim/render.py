"""Offscreen camera rendering on top of :class:`mujoco.Renderer`."""

from __future__ import annotations

import mujoco
import numpy as np

from stagegym._gl import INSTALL_HINT


class CameraRenderer:
    """Renders one named camera of a model at a fixed size, RGB and optionally depth.

    ``fast=True`` (observation cameras) switches off what dominates the cost of CPU rendering
    and matters little to a learner: shadows and reflections (about 6x), multisample
    anti-aliasing (about 2x), the skybox (about 1.5x; the background renders black) and fine
    tessellation of round geoms.
    ``fast=False`` (presentation frames and videos) keeps them all. The GL context is created on
    first use, so an env that never renders never needs a GL backend, and each subprocess of a
    vector env makes its own.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str,
        width: int,
        height: int,
        *,
        fast: bool = True,
    ) -> None:
        if model.camera(camera).id < 0:  # pragma: no cover - model.camera raises KeyError first
            raise KeyError(camera)
        self.model = model
        self.camera = camera
        self.width = int(width)
        self.height = int(height)
        self.fast = fast
        self._renderer: mujoco.Renderer | None = None
        #: heightfield id -> version last uploaded to this context
        self._hfield_versions: dict[int, int] = {}

    def _ensure(self) -> mujoco.Renderer:
        if self._renderer is None:
            quality = self.model.vis.quality
            saved = quality.offsamples, quality.numslices, quality.numstacks
            if self.fast:
                # read once, when the context is made: no multisampling, and coarser tessellation of
                # round geoms (a 64x64 frame costs about a third less; pixels change by ~0.2/255)
                quality.offsamples, quality.numslices, quality.numstacks = 0, 12, 6
            try:
                renderer = mujoco.Renderer(self.model, height=self.height, width=self.width)
            except Exception as exc:  # noqa: BLE001 - any GL failure gets the same advice
                raise RuntimeError(f"Could not create an offscreen OpenGL context: {exc}. {INSTALL_HINT}") from exc
            finally:
                quality.offsamples, quality.numslices, quality.numstacks = saved
            flags = renderer.scene.flags
            for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION, mujoco.mjtRndFlag.mjRND_SKYBOX):
                flags[flag] = int(not self.fast)
            self._renderer = renderer
        return self._renderer

    def sync_hfield(self, hfield_id: int, version: int) -> None:
        """Upload a heightfield whose ``model.hfield_data`` changed since ``version`` was last seen.

        Collisions read ``hfield_data`` directly, but a GL context keeps its own copy from when it was made.
        No context yet: nothing to do (one made later uploads the current field).
        """
        if self._renderer is None:
            self._hfield_versions[hfield_id] = version
            return
        if self._hfield_versions.get(hfield_id) == version:
            return
        r = self._renderer
        # mujoco.Renderer has no public upload call; its context and GL context are the ones it renders with
        r._gl_context.make_current()  # noqa: SLF001
        mujoco.mjr_uploadHField(self.model, r._mjr_context, hfield_id)  # noqa: SLF001
        self._hfield_versions[hfield_id] = version

    def rgb(self, data: mujoco.MjData) -> np.ndarray:
        """Return a fresh ``(H, W, 3)`` uint8 image of the camera."""
        r = self._ensure()
        r.update_scene(data, camera=self.camera)
        return r.render()  # mujoco.Renderer returns a new array on each call

    def rgb_depth(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Return RGB ``(H, W, 3)`` uint8 and depth ``(H, W, 1)`` float32 in metres from one scene update."""
        r = self._ensure()
        r.update_scene(data, camera=self.camera)
        rgb = r.render()
        r.enable_depth_rendering()
        try:
            depth = r.render()
        finally:
            r.disable_depth_rendering()
        return rgb, depth.astype(np.float32, copy=False)[..., None]

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
