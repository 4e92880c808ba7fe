"""Where the bundled presets live; a module of its own so that the command line can list them
without importing the experiments."""

from __future__ import annotations

from pathlib import Path

PRESET_DIR = Path(__file__).resolve().parent.parent / "configs"


def preset_names() -> list[str]:
    """The bundled presets' names (``uavnav/configs/NAME.toml``), sorted."""
    return sorted(p.stem for p in PRESET_DIR.glob("*.toml"))
