"""Turn the model's validation errors into one line on stderr and exit code 2."""

from __future__ import annotations

import sys
from collections.abc import Callable
from functools import wraps
from typing import ParamSpec, TypeVar

import typer
from pydantic import ValidationError

from inner_solver.plan import ParamError
from scenarios.loader import ScenarioError, describe_validation_error

P = ParamSpec("P")
R = TypeVar("R")
USAGE_ERROR = 2


def fail(message: str) -> typer.Exit:
    print(f"ateams: error: {message}", file=sys.stderr)
    return typer.Exit(USAGE_ERROR)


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
        except BrokenPipeError:  # a ConnectionError too: the reader left (``| head``), not an error
            raise
        except ConnectionError as exc:  # no router to reach, or the one started has exited
            raise fail(str(exc)) from None
        except TimeoutError as exc:  # no store answered (a mistyped run id, a store gone for good)
            raise fail(str(exc)) from None
        except OSError as exc:  # a file that cannot be read or written (an --out, --json, --plot)
            if exc.filename is None:
                raise
            raise fail(f"{exc.filename}: {exc.strerror or exc}") from None

    return wrapper
