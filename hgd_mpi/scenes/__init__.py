"""Scenes shipped with hgd_mpi; `hgd-mpi run NAME` finds them by name."""
from pathlib import Path

SCENE_DIR = Path(__file__).parent


def shipped_scenes():
    return sorted(p.stem for p in SCENE_DIR.glob("*.toml"))


def find_scene(name):
    """Path of a shipped scene called name (with or without .toml), or None."""
    path = SCENE_DIR / (name if name.endswith(".toml") else name + ".toml")
    return path if path.is_file() else None
