"""The trained policies mela ships as package data, so commands work as typed on a fresh install.

Each shipped policy is a ``<name>.pt`` policy file (the format of a run folder's ``policy.pt``:
weights, actor spec, meta, resolved config) and a ``<name>.json`` record beside it:
``sha256`` of the ``.pt``, the ``command`` and ``commit`` that trained it, when, and the
evaluation figures measured on it. ``mela eval --policy trotting`` (or ``fall-recovery``) names
one; ``mela cotrain`` starts from the shipped experts when no run is given; ``mela eval`` and
``mela analyze`` use the shipped ``mela`` policy when no policy or run is given.

May import: errors, paths-level helpers; nothing above the checkpoint layer (no CLI, no eval).
Add or replace a shipped policy with ``python -m melacli.policies.ship RUN NAME --command ...``.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from melacli.errors import MelaError

POLICY_DIR = Path(__file__).resolve().parent
"""Where the shipped ``.pt`` and ``.json`` files live."""

NAMES = ("fall-recovery", "trotting", "mela", "moe")
"""Names a shipped policy may have: the stage-1 experts and the stage-2 gated policies."""


def file_sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def available() -> list[str]:
    """Names of the shipped policies present in this install."""
    return [n for n in NAMES if (POLICY_DIR / f"{n}.pt").exists()]


def record(name: str) -> dict[str, Any]:
    """The ``<name>.json`` record of a shipped policy."""
    path = POLICY_DIR / f"{name}.json"
    try:
        return json.loads(path.read_text())
    except OSError:
        raise MelaError(f"policy '{name}': no record {path.name} beside it") from None
    except json.JSONDecodeError as e:
        raise MelaError(f"policy '{name}': {path.name} is not valid JSON ({e})") from None


def shipped_path(name: str, verify: bool = True) -> Path:
    """The ``.pt`` file of the shipped policy ``name``; checks it against its recorded sha256.

    Raises a one-line MelaError naming the choices when ``name`` is not shipped, or when the
    file no longer matches its record.
    """
    if name not in NAMES:
        raise MelaError(f"policy '{name}' is not shipped; choose one of {', '.join(NAMES)}")
    path = POLICY_DIR / f"{name}.pt"
    if not path.exists():
        have = ", ".join(available()) or "none"
        raise MelaError(f"policy '{name}' is not in this install (shipped here: {have})")
    if verify:
        want = record(name).get("sha256")
        got = file_sha256(path)
        if want != got:
            raise MelaError(
                f"policy '{name}': {path.name} does not match its record's sha256 "
                f"({got[:12]} vs {str(want)[:12]}); reinstall mela"
            )
    return path


def is_shipped_file(path: Path) -> bool:
    """True when ``path`` is one of the package's shipped ``.pt`` files."""
    return Path(path).resolve().parent == POLICY_DIR


def is_shipped_name(spec: str | Path) -> bool:
    """True when ``spec`` names a shipped policy rather than a path."""
    return str(spec) in NAMES
