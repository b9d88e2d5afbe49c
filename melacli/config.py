"""Configuration: strict pydantic models, TOML presets and ``--set dotted.key=value`` overrides.

Every config model derives from :class:`StrictModel` (unknown keys rejected, values validated on
assignment). A *preset* is a TOML file in ``presets/<stage>/<name>.toml`` holding a partial or
full config; values it leaves out take the model's defaults. Overrides are parsed as TOML values
(``--set sac.lr=1e-3``, ``--set env.filter_cutoff_hz=3``, ``--set env.name="x"``), falling back to a
plain string.
"""

from __future__ import annotations

import tomllib
import typing
from pathlib import Path
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError, ValidationInfo, field_validator

from melacli.errors import MelaError
from melacli.paths import presets_dir

M = TypeVar("M", bound=BaseModel)


class StrictModel(BaseModel):
    """Base of every config model: unknown keys are errors, assignments are validated, numbers
    must be finite (NaN and infinities are rejected) and ``true``/``false`` is not a number."""

    model_config = ConfigDict(
        extra="forbid", validate_assignment=True, frozen=False, allow_inf_nan=False
    )

    @field_validator("*", mode="before")
    @classmethod
    def _no_bool_as_number(cls, v: Any, info: ValidationInfo) -> Any:
        """pydantic's lax mode reads ``true`` as 1.0 for a float field: refuse it."""
        if info.field_name is None or not _holds_bool(v):
            return v
        field = cls.model_fields.get(info.field_name)
        if field is not None and not _mentions_bool(field.annotation):
            raise ValueError("expected a number, not true/false")
        return v


def _holds_bool(v: Any) -> bool:
    if isinstance(v, bool):
        return True
    return isinstance(v, list | tuple) and any(_holds_bool(x) for x in v)


def _mentions_bool(ann: Any) -> bool:
    """Whether a type annotation admits a bool anywhere (bool, bool | None, Any, ...)."""
    if ann is bool or ann is Any:
        return True
    return any(_mentions_bool(a) for a in typing.get_args(ann))


def format_validation_error(err: ValidationError, prefix: str = "") -> str:
    """One ``field: problem`` line per error in ``err``."""
    lines = []
    errors = err.errors()
    child_locs = {tuple(e["loc"][:-1]) for e in errors if len(e["loc"]) > 1}
    for e in errors:
        if e["type"] == "too_short" and tuple(e["loc"]) in child_locs:
            continue  # "at least 1 item after validation": its items' errors say why
        loc = ".".join(str(p) for p in e["loc"]) or "(root)"
        if prefix:
            loc = f"{prefix}.{loc}"
        msg = e["msg"]
        if e["type"] == "extra_forbidden":
            msg = "unknown key (check the spelling; `mela presets show` lists valid keys)"
        elif e["type"] == "finite_number":
            msg = f"{e.get('input')!r} is not a finite number (give a finite value)"
        elif msg.startswith("Value error, "):
            msg = msg[len("Value error, ") :]
        lines.append(f"{loc}: {msg}")
    return "\n".join(lines)


def split_names(v: object) -> object:
    """A ``--set`` list of names as a list: ``a,b`` or ``[a,b]`` (quotes stripped); anything
    else (a parsed list, a tuple) as it is. For ``mode="before"`` field validators."""
    if isinstance(v, str):
        return [f.strip().strip("'\"") for f in v.strip("[]").split(",") if f.strip()]
    return v


def parse_override(item: str) -> tuple[list[str], Any]:
    """Parse ``a.b.c=value`` into (["a", "b", "c"], value); value as TOML, else a string."""
    if "=" not in item:
        raise MelaError(f"--set {item}: expected dotted.key=value, e.g. --set sac.lr=1e-3")
    key, raw = item.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise MelaError(f"--set {item}: empty key; expected dotted.key=value")
    raw = raw.strip()
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict[str, Any], overrides: list[str]) -> dict[str, Any]:
    """Return a copy of ``data`` with each ``dotted.key=value`` override set (nested dicts made)."""
    out = _deep_copy(data)
    for item in overrides:
        path, value = parse_override(item)
        node = out
        for p in path[:-1]:
            nxt = node.get(p)
            if not isinstance(nxt, dict):
                nxt = {}
                node[p] = nxt
            node = nxt
        node[path[-1]] = value
    return out


def _deep_copy(d: dict[str, Any]) -> dict[str, Any]:
    return {k: _deep_copy(v) if isinstance(v, dict) else v for k, v in d.items()}


def deep_merge(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """Recursively merge ``top`` over ``base`` (returns a new dict)."""
    out = _deep_copy(base)
    for k, v in top.items():
        if isinstance(v, dict) and isinstance(out.get(k), dict):
            out[k] = deep_merge(out[k], v)
        else:
            out[k] = v
    return out


def list_presets() -> dict[str, Path]:
    """All presets as ``{"<stage>/<name>": path}``, sorted."""
    root = presets_dir()
    found = {}
    for p in sorted(root.glob("*/*.toml")):
        found[f"{p.parent.name}/{p.stem}"] = p
    return found


def resolve_preset(name_or_path: str, stage: str | None = None) -> Path:
    """Find a preset by path, ``stage/name`` or (with ``stage`` given) bare ``name``."""
    p = Path(name_or_path)
    if p.suffix == ".toml" and p.exists():
        return p
    presets = list_presets()
    for key in ([f"{stage}/{name_or_path}"] if stage else []) + [name_or_path]:
        if key in presets:
            return presets[key]
    choices = sorted(k for k in presets if stage is None or k.startswith(f"{stage}/"))
    raise MelaError(
        f"preset: '{name_or_path}' not found; "
        f"choose one of {', '.join(choices)} or give a .toml path"
    )


def read_toml(path: Path) -> dict[str, Any]:
    """Read a TOML file, turning syntax errors into one-line MelaErrors."""
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        raise MelaError(f"{path}: invalid TOML ({e})") from None
    except UnicodeDecodeError:
        raise MelaError(f"{path}: is not UTF-8 text (TOML files must be UTF-8)") from None
    except OSError as e:
        raise MelaError(f"{path}: cannot read ({e.strerror})") from None


def build_config(
    model: type[M],
    preset: str | None = None,
    overrides: list[str] | None = None,
    stage: str | None = None,
    base: dict[str, Any] | None = None,
) -> M:
    """Build and validate ``model`` from ``base`` <- preset file <- ``--set`` overrides.

    Raises MelaError with one ``field: problem`` line per error.
    """
    data: dict[str, Any] = dict(base or {})
    if preset is not None:
        path = resolve_preset(preset, stage)
        raw = read_toml(path)
        if not raw:
            raise MelaError(
                f"preset: {path} is empty; write the settings it should change (an empty "
                "preset is almost always a mistake; use --preset paper for the defaults)"
            )
        raw.pop("description", None)
        data = deep_merge(data, raw)
    data = apply_overrides(data, overrides or [])
    try:
        return model.model_validate(data)
    except ValidationError as e:
        raise MelaError(format_validation_error(e)) from None


def preset_description(path: Path) -> str:
    """The top-level ``description`` string of a preset file, or ''."""
    return str(read_toml(path).get("description", ""))


def describe_model(model: BaseModel, prefix: str = "") -> list[tuple[str, Any, str]]:
    """Flatten a config into ``(dotted.key, value, description)`` rows for display."""
    rows: list[tuple[str, Any, str]] = []
    for name, field in type(model).model_fields.items():
        value = getattr(model, name)
        key = f"{prefix}{name}"
        if isinstance(value, BaseModel):
            rows.extend(describe_model(value, prefix=f"{key}."))
        else:
            rows.append((key, value, field.description or ""))
    return rows
