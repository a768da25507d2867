"""Load a scenario by built-in name or from a user's TOML or JSON file."""

from __future__ import annotations

import json
import tomllib
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from scenarios.model import Scenario

BUILTINS = ("scenario1", "scenario2", "scenario3")


class ScenarioError(ValueError):
    """A scenario that cannot be loaded; the message is one line naming the field and value."""


def builtin_names() -> tuple[str, ...]:
    return BUILTINS


def load_scenario(source: str | Path) -> Scenario:
    """``load_scenario("scenario1")`` for a built-in, or a path to a ``.toml`` / ``.json`` file."""
    if isinstance(source, str) and source in BUILTINS:
        return _builtin(source)
    path = Path(source)
    if not path.exists():
        if isinstance(source, str) and "/" not in source and not path.suffix:
            raise ScenarioError(
                f"unknown scenario {source!r}: built-ins are {', '.join(BUILTINS)}, "
                "or give a path to a .toml or .json file"
            )
        raise ScenarioError(f"scenario file {str(path)!r} does not exist")
    return parse_scenario(path.read_bytes(), path.suffix.lower(), str(path))


def parse_scenario(data: bytes, suffix: str, label: str) -> Scenario:
    """Validate raw TOML or JSON text into a Scenario."""
    raw: Any
    try:
        if suffix == ".toml":
            raw = tomllib.loads(data.decode("utf-8"))
        elif suffix == ".json":
            raw = json.loads(data)
        else:
            raise ScenarioError(f"{label}: unknown scenario format {suffix!r}; use .toml or .json")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{label}: not valid {suffix[1:].upper()}: {exc}") from None
    if not isinstance(raw, dict):
        raise ScenarioError(f"{label}: expected a table of scenario fields, got {type(raw).__name__}")
    try:
        return Scenario.model_validate(raw)
    except ValidationError as exc:
        raise ScenarioError(f"{label}: {describe_validation_error(exc)}") from None


def describe_validation_error(exc: ValidationError) -> str:
    """One line: the field path, what is wrong, and the value given."""
    errors = exc.errors()
    missing = [".".join(str(p) for p in e["loc"]) for e in errors if e["type"] == "missing"]
    if len(missing) > 1 and len(missing) == len(errors):  # say them all: the input is not one of them
        return f"fields required: {', '.join(missing)}"
    err = errors[0]
    loc = ".".join(str(p) for p in err["loc"]) or "scenario"
    msg = err["msg"].removeprefix("Value error, ")
    more = f" (+{exc.error_count() - 1} more)" if exc.error_count() > 1 else ""
    value = err.get("input")
    if err["type"] == "missing":  # the input shown would be the whole enclosing table
        return f"field {loc}: {msg}{more}"
    shown = repr(value) if not isinstance(value, dict | list) or len(repr(value)) < 60 else "..."
    return f"field {loc}: {msg} (got {shown}){more}"


@cache
def _builtin(name: str) -> Scenario:
    data = resources.files("scenarios").joinpath("data", f"{name}.toml").read_bytes()
    return parse_scenario(data, ".toml", name)
