"""Loading the packaged MJCF assets as :class:`mujoco.MjSpec` objects."""

from __future__ import annotations

from importlib import resources

import mujoco


def asset_path(relative: str) -> str:
    """Absolute path of a file shipped in ``stagegym.envs_xml`` (e.g. ``"abb/desk.xml"``)."""
    ref = resources.files("stagegym.envs_xml").joinpath(relative)
    if not ref.is_file():
        raise FileNotFoundError(
            f"stagegym asset {relative!r} is missing from the installed package "
            f"({resources.files('stagegym.envs_xml')}); reinstall stagegym (`pip install -e .`)."
        )
    return str(ref)


def load_spec(relative: str) -> mujoco.MjSpec:
    """Parse a packaged MJCF file into an editable spec."""
    return mujoco.MjSpec.from_file(asset_path(relative))
