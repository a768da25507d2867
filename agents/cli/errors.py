"""Turn errors into one line on stderr and an exit code that says whether to try again.

Exit code 2 is bad input (a usage error: the same command fails the same way); 75 (sysexits'
EX_TEMPFAIL) is a bus that did not answer: no router to reach, no store on the run, which a
later try can find (a hub machine not up yet). ``ateams launch`` and the systemd units restart
the second and not the first. 143 (128 + SIGTERM, as a shell reports a process a SIGTERM
ended) is a process stopped from outside: not restarted, and not a run that has stopped (0)."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from pathlib import Path
from typing import ParamSpec, TypeVar

import typer
from pydantic import ValidationError

from inner_solver.plan import ParamError
from population_store.protocol import ProtocolError
from scenarios.loader import ScenarioError, describe_validation_error

P = ParamSpec("P")
R = TypeVar("R")
USAGE_ERROR = 2
UNAVAILABLE = 75
TERMINATED = 143


def fail(message: str, code: int = USAGE_ERROR) -> typer.Exit:
    print(f"ateams: error: {message}", file=sys.stderr)
    return typer.Exit(code)


def pictures() -> list[str]:
    """The file types matplotlib writes (.png first), imported only for a --plot."""
    from matplotlib.backend_bases import FigureCanvasBase

    return [".png", *sorted(f".{k}" for k in FigureCanvasBase.get_supported_filetypes() if k != "png")]


def output_file(path: Path | None, option: str, picture: bool = False) -> Path | None:
    """An output file checked before the work that fills it (a solve, a run): its folder exists
    and it is not one; a picture without a file type becomes a .png, one of a type matplotlib
    does not write is refused (its error came as a traceback after the solve)."""
    if path is None:
        return None
    if path.is_dir():
        raise fail(f"{option} {path}: is a folder, not a file")
    if picture and not path.suffix:
        path = path.with_suffix(".png")
    if picture and path.suffix.lower() not in (kinds := pictures()):
        raise fail(f"{option} {path}: a picture is {', '.join(kinds)}, not {path.suffix}")
    if not path.parent.is_dir():
        raise fail(f"{option} {path}: no folder {path.parent}")
    return path


def connection_code(exc: ConnectionError) -> int:
    """UNAVAILABLE, but USAGE_ERROR for a bad endpoint or zenoh config (a BusConfigError, a
    ConnectionError too; raised only once the bus module is loaded, which this one does not
    import: it would load zenoh for every command)."""
    bus = sys.modules.get("population_store.bus")
    return USAGE_ERROR if bus is not None and isinstance(exc, bus.BusConfigError) else UNAVAILABLE


def one_line_errors(fn: Callable[P, R]) -> Callable[P, R]:
    """Bad input gets a precise line, never a traceback."""

    @wraps(fn)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return fn(*args, **kwargs)
        except (ScenarioError, ParamError) as exc:
            raise fail(str(exc)) from None
        except ValidationError as exc:
            raise fail(describe_validation_error(exc)) from None
        except ProtocolError as exc:  # a store of another release, say: asking again will not help
            raise fail(str(exc)) from None
        except BrokenPipeError:  # a ConnectionError too: the reader left (``| head``), not an error
            raise
        except ConnectionError as exc:  # no router to reach, or the one started has exited
            raise fail(str(exc), connection_code(exc)) from None
        except TimeoutError as exc:  # no store answered (a store not up yet, or a mistyped run id)
            raise fail(str(exc), UNAVAILABLE) from None
        except OSError as exc:  # a file that cannot be read or written (an --out, --json, --plot)
            if exc.filename is None:
                raise
            raise fail(f"{exc.filename}: {exc.strerror or exc}") from None

    return wrapper
