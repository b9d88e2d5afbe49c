"""What a sweep runs: the specification (flags or a TOML file) and its expansion into runs.

A sweep is the grid ``presets x architectures (cotrain) x grid values x seeds``; every point is
one ordinary ``mela pretrain``/``mela cotrain`` run, made by the same runner with the same
config as the command :attr:`RunPlan.command` would make by hand.

TOML form (``mela sweep --spec sweep.toml``)::

    command = "pretrain"          # or "cotrain"
    stage = "fall-recovery"       # pretrain: fall-recovery | trotting; cotrain: cotrain
    seeds = [0, 1, 2]
    presets = ["quick"]
    architectures = []            # cotrain: ["mela", "moe"]
    overrides = ["train.total_samples=100000"]      # --set, every run
    [grid]
    "sac.lr" = [1e-4, 3e-4]      # one setting per value (TOML values, as --set reads them)
"""

from __future__ import annotations

import itertools
import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, model_validator

from melacli.config import StrictModel, format_validation_error, parse_override, read_toml
from melacli.errors import MelaError

MAX_RUNS = 1000
"""More runs than this in one sweep is almost certainly a typo in the grid."""


class SweepSpec(StrictModel):
    """The grid of a sweep, as given (``sweep.json`` stores it; a re-run compares against it)."""

    command: Literal["pretrain", "cotrain"] = Field(description="which runner every run uses")
    stage: Literal["fall-recovery", "trotting", "cotrain"] = Field(
        description="pretrain: fall-recovery | trotting; cotrain: cotrain"
    )
    seeds: list[int] = Field(min_length=1, description="train.seed of each run of a setting")
    presets: list[str] = Field(default_factory=lambda: ["paper"], min_length=1)
    architectures: list[Literal["mela", "moe"]] = Field(
        default_factory=list, description="cotrain only: one setting per architecture"
    )
    grid: dict[str, list[str]] = Field(
        default_factory=dict, description="dotted.key -> values (TOML literals, as for --set)"
    )
    overrides: list[str] = Field(default_factory=list, description="--set items of every run")
    fall_recovery: str = Field("fall-recovery", description="cotrain: stage-1 expert")
    trotting: str = Field("trotting", description="cotrain: stage-1 expert")
    device: str | None = Field(None, description="torch device of every run (default: sac.device)")
    cpus_per_run: float | None = Field(
        None, gt=0, description="CPUs each run declares to Ray (default: from its config)"
    )

    @model_validator(mode="after")
    def _consistent(self) -> SweepSpec:
        if (self.command == "cotrain") != (self.stage == "cotrain"):
            raise ValueError(
                f"stage '{self.stage}' does not go with command '{self.command}' "
                "(pretrain: fall-recovery | trotting; cotrain: cotrain)"
            )
        if self.architectures and self.command != "cotrain":
            raise ValueError("architectures: only for cotrain sweeps")
        if len(set(self.seeds)) != len(self.seeds):
            raise ValueError(f"seeds: {self.seeds} repeats a seed; give each seed once")
        if any(not 0 <= s <= 2**31 - 1 for s in self.seeds):
            raise ValueError("seeds: each must be in 0..2147483647")
        for name, values in (("presets", self.presets), ("architectures", self.architectures)):
            if len(set(values)) != len(values):
                raise ValueError(f"{name}: {values} repeats a value")
        try:
            fixed = {".".join(parse_override(o)[0]) for o in self.overrides}
        except MelaError as e:
            raise ValueError(str(e)) from None
        for key, values in self.grid.items():
            if not values:
                raise ValueError(f"grid: {key} has no values; give key=v1,v2")
            if len(set(values)) != len(values):
                raise ValueError(f"grid: {key} repeats a value ({', '.join(values)})")
            if key in fixed:
                raise ValueError(f"grid: {key} is also in --set; keep it in one of them")
        for key in [*self.grid, *fixed]:
            if key in ("train.seed", "architecture"):
                what = "--seeds" if key == "train.seed" else "--architecture"
                raise ValueError(
                    f"{key}: the sweep sets it from {what}; remove it from --set/--grid"
                )
        return self


@dataclass(frozen=True)
class RunPlan:
    """One run of a sweep: where it goes, what it is, and what it asks of the cluster."""

    name: str
    """Folder name under ``SWEEP/runs/`` (``<setting>-seed<k>``)."""
    setting: str
    """The setting it belongs to: every grid value but the seed (e.g. ``quick sac.lr=1e-4``)."""
    seed: int
    command: str
    stage: str
    preset: str
    overrides: list[str]
    """The complete ``--set`` list of the run (grid values, fixed overrides, the seed)."""
    cpus: float
    """CPUs declared to Ray: env workers (processes, or threads when there are none) plus the
    learner, capped later to the cluster's largest node."""
    fall_recovery: str | None = None
    trotting: str | None = None
    argv: list[str] = field(default_factory=list)
    """The same run by hand: ``mela pretrain ...`` / ``mela cotrain ...`` (without ``--out``)."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, d: dict[str, Any]) -> RunPlan:
        return cls(**d)


def split_values(text: str) -> list[str]:
    """``"1e-4,3e-4"`` -> ``["1e-4", "3e-4"]``; commas inside ``[...]``, ``{...}`` or quotes
    do not split (``"[64,64],[256,256]"`` is two values)."""
    out, depth, quote, cur = [], 0, "", ""
    for ch in text:
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
            continue
        cur += ch
    out.append(cur.strip())
    return [v for v in out if v]


def parse_seeds(text: str) -> list[int]:
    """``"0,1,2"`` or ``"0-4"`` (inclusive) or a mix -> seeds; a one-line error otherwise."""
    seeds: list[int] = []
    for part in split_values(text):
        m = re.fullmatch(r"(\d+)\s*-\s*(\d+)", part)
        try:
            if m:
                lo, hi = int(m.group(1)), int(m.group(2))
                if hi < lo:
                    raise ValueError
                seeds.extend(range(lo, hi + 1))
            else:
                seeds.append(int(part))
        except ValueError:
            raise MelaError(
                f"--seeds: '{part}' is not a seed or a range; give e.g. --seeds 0,1,2 or 0-4"
            ) from None
    if not seeds:
        raise MelaError("--seeds: no seeds given; give e.g. --seeds 0,1,2")
    return seeds


def parse_grid(items: list[str]) -> dict[str, list[str]]:
    """``["sac.lr=1e-4,3e-4", ...]`` -> ``{"sac.lr": ["1e-4", "3e-4"]}``."""
    grid: dict[str, list[str]] = {}
    for item in items:
        if "=" not in item:
            raise MelaError(
                f"--grid {item}: expected dotted.key=v1,v2, e.g. --grid sac.lr=1e-4,3e-4"
            )
        key, raw = (s.strip() for s in item.split("=", 1))
        if not key or any(not p for p in key.split(".")):
            raise MelaError(f"--grid {item}: empty key; expected dotted.key=v1,v2")
        if key in grid:
            raise MelaError(f"--grid {key}: given twice; list all its values once (key=v1,v2)")
        grid[key] = split_values(raw)
    return grid


def make_spec(data: dict[str, Any], where: str | None = None) -> SweepSpec:
    """Validate a spec (from flags, a TOML file or ``sweep.json``): one ``field: problem`` line
    per error, prefixed with ``where`` (the file) when given."""
    try:
        spec = SweepSpec.model_validate(data)
    except ValidationError as e:
        lines = [ln.removeprefix("(root): ") for ln in format_validation_error(e).splitlines()]
        raise MelaError("\n".join(f"{where}: {ln}" if where else ln for ln in lines)) from None
    return _absolute_paths(spec)


def load_spec_toml(path: Path) -> SweepSpec:
    """A spec from a TOML file (grid values as TOML values: ``"sac.lr" = [1e-4, 3e-4]``)."""
    data = read_toml(Path(path))
    grid = data.get("grid")
    if isinstance(grid, dict):
        data["grid"] = {
            k: [_toml_literal(v) for v in (vals if isinstance(vals, list) else [vals])]
            for k, vals in grid.items()
        }
    return make_spec(data, where=str(path))


def _toml_literal(v: Any) -> str:
    """A TOML value as the ``--set`` text that parses back to it."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, list):
        return "[" + ",".join(_toml_literal(x) for x in v) + "]"
    if isinstance(v, int | float):
        return repr(v)
    raise MelaError(f"grid: value {v!r} has a type --set cannot give (use numbers, strings, lists)")


def _absolute_paths(spec: SweepSpec) -> SweepSpec:
    """Paths that exist here (a preset .toml, stage-1 runs) made absolute: Ray workers start in
    other folders, other nodes in other file systems' views."""

    def fix(p: str) -> str:
        return str(Path(p).resolve()) if Path(p).exists() else p

    return spec.model_copy(
        update={
            "presets": [fix(p) if p.endswith(".toml") else p for p in spec.presets],
            "fall_recovery": fix(spec.fall_recovery),
            "trotting": fix(spec.trotting),
        }
    )


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9._=+-]+", "_", text).strip("_") or "run"


def _preset_label(preset: str) -> str:
    return Path(preset).stem if preset.endswith(".toml") else preset


def expand(spec: SweepSpec) -> list[RunPlan]:
    """Every run of ``spec``, in order (setting by setting, seeds within), each config
    validated now (a bad value fails before anything starts)."""
    from melacli.train.runconfig import load_run_config

    if spec.command == "cotrain":  # the stage-1 experts must be there before anything starts
        from melacli.checkpoint import resolve_policy_file

        for flag, path in (("--fall-recovery", spec.fall_recovery), ("--trotting", spec.trotting)):
            try:
                resolve_policy_file(path)
            except MelaError as e:
                raise MelaError(f"{flag}: {e}") from None
    archs: list[str | None] = list(spec.architectures) or [None]
    keys = list(spec.grid)
    combos = list(itertools.product(spec.presets, archs, *(spec.grid[k] for k in keys)))
    if len(combos) * len(spec.seeds) > MAX_RUNS:
        raise MelaError(
            f"grid: {len(combos) * len(spec.seeds)} runs, more than {MAX_RUNS}; "
            "narrow --grid/--seeds or split the sweep"
        )
    runs: list[RunPlan] = []
    names: set[str] = set()
    for preset, arch, *values in combos:
        grid_sets = [f"{k}={v}" for k, v in zip(keys, values)]
        parts = [_preset_label(preset)] + ([f"arch={arch}"] if arch else []) + grid_sets
        setting = " ".join(parts)
        for seed in spec.seeds:
            overrides = [*spec.overrides, *grid_sets]
            if arch is not None:
                overrides.append(f'architecture="{arch}"')
            overrides.append(f"train.seed={seed}")
            cfg = load_run_config(spec.stage, preset, overrides)
            t = cfg.train
            cpus = spec.cpus_per_run or float(
                (t.env_processes if t.env_processes > 0 else t.n_threads) + 1
            )
            name = f"{_slug('_'.join(parts))}-seed{seed}"
            if name in names:
                raise MelaError(
                    f"grid: two settings share the folder name {name}; make their values differ "
                    "in more than punctuation"
                )
            names.add(name)
            runs.append(
                RunPlan(
                    name=name,
                    setting=setting,
                    seed=seed,
                    command=spec.command,
                    stage=spec.stage,
                    preset=preset,
                    overrides=overrides,
                    cpus=cpus,
                    fall_recovery=spec.fall_recovery if spec.command == "cotrain" else None,
                    trotting=spec.trotting if spec.command == "cotrain" else None,
                    argv=_argv(spec, preset, overrides),
                )
            )
    return runs


def _argv(spec: SweepSpec, preset: str, overrides: list[str]) -> list[str]:
    if spec.command == "cotrain":
        head = ["mela", "cotrain", "--fall-recovery", spec.fall_recovery]
        head += ["--trotting", spec.trotting]
    else:
        head = ["mela", "pretrain", spec.stage]
    head += ["--preset", preset]
    if spec.device:
        head += ["--device", spec.device]
    for o in overrides:
        head += ["--set", o]
    return head
