"""Team files: which processes to start on this machine, and how (TOML, validated)."""

from __future__ import annotations

import difflib
import os
import tomllib
from pathlib import Path
from typing import Annotated, Literal, get_args

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    ValidationError,
    field_validator,
    model_validator,
)


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


def _endpoints(v: list[str]) -> list[str]:
    from population_store.bus import BusConfigError, check_endpoints

    try:
        check_endpoints(v)
    except BusConfigError as exc:  # a ConnectionError: pydantic reports ValueErrors
        raise ValueError(str(exc)) from None
    return v


def _config_file(v: Path | None) -> Path | None:
    from population_store.bus import BusConfigError, check_config_file

    try:
        check_config_file(v)
    except BusConfigError as exc:
        raise ValueError(str(exc)) from None
    return v


# Checked when the file is read: a process started with a bad one exits at once, and the
# launcher would restart it for ever (the endpoints and the config files; the store's settings
# in TeamFile).
Endpoints = Annotated[list[str], AfterValidator(_endpoints)]
ConfigFile = Annotated[Path | None, AfterValidator(_config_file)]


class BusSection(_Section):
    """How this file's processes reach the bus: endpoints, or a zenoh config file (TLS, auth)."""

    connect: Endpoints = ["tcp/127.0.0.1:7447"]
    config: ConfigFile = None


class RouterSection(_Section):
    """A router on this machine; ``connect`` joins it to another machine's router."""

    listen: Endpoints = ["tcp/127.0.0.1:7447"]
    connect: Endpoints = []
    config: ConfigFile = None


class StoreSection(_Section):
    db: Path


class RunSection(_Section):
    id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")
    scenario: str = "scenario1"
    population_size: int = Field(30, ge=2)
    rounds: int = Field(5, ge=1)
    patient_kinds: list[str] = ["sweep"]  # agent kinds whose evaluations do not fill the rounds
    max_evals: int | None = Field(None, ge=1)
    max_minutes: float | None = Field(None, gt=0)
    seed: int = Field(0, ge=0)
    time_limit: float | None = Field(None, gt=0)
    budget: int | None = Field(None, ge=1)

    @field_validator("patient_kinds")
    @classmethod
    def _patient_kinds(cls, v: list[str]) -> list[str]:
        from agents.run import check_patient_kinds

        try:
            return check_patient_kinds(v)
        except ValueError as exc:
            raise ValueError(f"{exc} (a list, [] to count every evaluation)") from None


class AgentsSection(_Section):
    constructor: int = Field(0, ge=0, le=16)
    ga: int = Field(0, ge=0, le=16)
    nm: int = Field(0, ge=0, le=16)
    compass: int = Field(0, ge=0, le=16)
    sweep: int = Field(0, ge=0, le=16)
    destroyer: int = Field(0, ge=0, le=16)


class SuperviseSection(_Section):
    restart: bool = True
    backoff_s: float = Field(1.0, gt=0)
    max_backoff_s: float = Field(30.0, gt=0)


class TeamFile(_Section):
    """One machine's share of a team. Relative paths are relative to the current directory."""

    bus: BusSection = BusSection()
    router: RouterSection | None = None
    store: StoreSection | None = None
    run: RunSection
    agents: AgentsSection = AgentsSection()
    workers: int | Literal["cores"] = 0
    evaluator: str = "inner"
    supervise: SuperviseSection = SuperviseSection()

    @field_validator("evaluator")
    @classmethod
    def _evaluator(cls, v: str) -> str:
        from agents.evaluators import check_evaluator

        return check_evaluator(v)

    @field_validator("workers", mode="before")
    @classmethod
    def _workers(cls, v: object) -> object:
        """Checked before the union's own checks, whose error named its branch
        (``workers.int``) and not the value."""
        if v == "cores" or (isinstance(v, int) and not isinstance(v, bool) and 0 <= v <= 256):
            return v
        raise ValueError(f'expected a number of workers 0-256 or "cores", got {v!r}')

    @model_validator(mode="after")
    def _store_settings(self) -> TeamFile:
        """What the store of this file is started with (a store that exits at once on it would
        be restarted for ever): a scenario it can load (only the store loads it: a worker's or
        an agent's machine need not have the file), a database that can hold this run (not a
        folder or another program's file, not another run's)."""
        if self.store is None:
            return self
        from population_store.sqlite_store import SqliteStore, StoreFileError, check_store_path
        from scenarios import ScenarioError, load_scenario

        try:
            load_scenario(self.run.scenario)
        except ScenarioError as exc:
            raise ValueError(f"run.scenario: {exc}") from None
        try:
            check_store_path(self.store.db)
        except StoreFileError as exc:
            raise ValueError(f"store.db {exc.filename}: {exc.strerror}") from None
        recorded = SqliteStore.read_config(self.store.db) if self.store.db.is_file() else None
        if recorded is not None and recorded.run != self.run.id:
            raise ValueError(f"store.db {self.store.db} holds run {recorded.run!r}, not {self.run.id!r}")
        return self

    @property
    def worker_count(self) -> int:
        return (os.cpu_count() or 1) if self.workers == "cores" else int(self.workers)


class TeamFileError(ValueError):
    """A team file that cannot be used; one line naming the field."""


def load_team_file(path: Path) -> TeamFile:
    try:
        raw = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise TeamFileError(f"team file {str(path)!r} does not exist") from None
    except OSError as exc:  # a folder, a file it may not read
        raise TeamFileError(f"team file {str(path)!r}: {exc.strerror or exc}") from None
    except UnicodeDecodeError:
        raise TeamFileError(f"{path}: not a text file (not UTF-8)") from None
    except tomllib.TOMLDecodeError as exc:
        raise TeamFileError(f"{path}: not valid TOML: {exc}") from None
    try:
        return TeamFile.model_validate(raw)
    except ValidationError as exc:
        e = exc.errors()[0]
        loc = ".".join(str(p) for p in e["loc"])
        where = f"field {loc}: " if loc else ""  # a check across sections names its fields itself
        if e["type"] == "extra_forbidden":  # pydantic's "Extra inputs are not permitted"
            raise TeamFileError(f"{path}: {unknown_key(e['loc'])}") from None
        raise TeamFileError(f"{path}: {where}{e['msg'].removeprefix('Value error, ')}") from None


def unknown_key(loc: tuple) -> str:
    """An unknown key named with the keys of its table, the nearest first (a typo: max_eval)."""
    model: type[BaseModel] = TeamFile
    for part in loc[:-1]:
        annotation = model.model_fields[str(part)].annotation
        model = next(
            a for a in (annotation, *get_args(annotation)) if isinstance(a, type) and issubclass(a, BaseModel)
        )
    name, known = str(loc[-1]), list(model.model_fields)
    near = difflib.get_close_matches(name, known, n=1)
    table = f"[{'.'.join(map(str, loc[:-1]))}] " if len(loc) > 1 else ""
    hint = f"did you mean {near[0]}? " if near else ""
    return f"unknown key {table}{name}: {hint}the keys are {', '.join(known)}"
