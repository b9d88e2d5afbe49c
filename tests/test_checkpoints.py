"""The experiment checkpoints in ``benchmarks/checkpoints/``: every file is recorded in that
folder's README with its sha256, command and code commit, matches the record, and loads."""

from __future__ import annotations

import re
from functools import cache
from pathlib import Path

import pytest

from melacli.checkpoint import load_policy
from melacli.policies import file_sha256

FOLDER = Path(__file__).resolve().parents[1] / "benchmarks" / "checkpoints"
ROW = re.compile(r"^\| `(?P<file>[\w.-]+\.pt)` \| (?P<sha>[0-9a-f]{12}) \| (?P<rest>.*)\|\s*$")


@cache
def _records() -> dict[str, tuple[str, str]]:
    """file name -> (sha256 prefix, rest of the row), from the README's table (read once)."""
    out: dict[str, tuple[str, str]] = {}
    for line in (FOLDER / "README.md").read_text().splitlines():
        m = ROW.match(line)
        if m:
            out[m["file"]] = (m["sha"], m["rest"])
    return out


def _files() -> list[str]:
    return sorted(p.name for p in FOLDER.glob("*.pt"))


def test_every_checkpoint_file_is_recorded_and_every_record_has_its_file() -> None:
    assert _files(), "no checkpoint files"
    assert sorted(_records()) == _files()


@pytest.mark.parametrize("name", _files())
def test_checkpoint_matches_its_record_and_loads(name: str) -> None:
    sha, rest = _records()[name]
    path = FOLDER / name
    assert file_sha256(path)[:12] == sha
    cells = [c.strip() for c in rest.split(" | ")]
    command, commit = cells[0], cells[1]
    # the command that made it, written out or as another recorded checkpoint's (or the row
    # above's: "the same with ...") plus options
    others = [n.removesuffix(".pt") for n in _records() if n != name]
    assert (
        "`mela " in command or command.startswith("the same") or any(o in command for o in others)
    ), command
    assert re.fullmatch(r"[0-9a-f]{7,40}( \(.*\))?", commit), commit
    actor, blob = load_policy(path)
    assert blob["meta"]["stage"] in ("trotting", "cotrain")
    assert sum(p.numel() for p in actor.parameters()) > 0
