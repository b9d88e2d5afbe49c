"""Where the package's data lives: ``robots/`` (MJCF) and ``presets/`` (TOML).

In a source checkout (including ``pip install -e .``) these are the repository's top-level
folders; in a wheel they are installed as ``melacli/_robots`` and ``melacli/_presets``.
"""

from __future__ import annotations

from pathlib import Path

_PKG = Path(__file__).resolve().parent


def _find(name: str) -> Path:
    for cand in (_PKG.parent / name, _PKG / f"_{name}"):
        if cand.is_dir():
            return cand
    raise FileNotFoundError(f"mela data folder '{name}' not found beside {_PKG}")


def robots_dir() -> Path:
    """Folder holding ``jueying/`` and other robot models."""
    return _find("robots")


def presets_dir() -> Path:
    """Folder holding ``<stage>/<name>.toml`` presets."""
    return _find("presets")
