"""One-line answers to bad input for every console script.

A scenario file that does not parse, a goal inside an obstacle, a team spec with a wrong
field, a model or config file that is not there: the user gets one line on stderr that names
the program, the file and the field, and exit status 2, not a Python traceback. Every
``main()`` behind a console script in ``setup.py`` is wrapped in :func:`console_main`.

Only the project's input errors are caught (:class:`core.spec.ConfigError` and its kinds,
such as ``ScenarioError``; a missing file, :class:`resources.ResourceNotFound` among them;
YAML that does not parse): a bug still shows its traceback.
"""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Any, TypeVar

from mrnav_ros.core.spec import ConfigError

__all__ = ["INPUT_ERRORS", "console_main", "one_line"]

F = TypeVar("F", bound=Callable[..., Any])


def _input_errors() -> tuple[type[BaseException], ...]:
    import yaml

    return (ConfigError, FileNotFoundError, IsADirectoryError, NotADirectoryError,
            yaml.YAMLError)


INPUT_ERRORS = _input_errors()
"""The exception types that mean bad input, not a bug."""


def one_line(exc: BaseException) -> str:
    """``exc``'s message on one line (a YAML parser's multi-line report joined by spaces)."""
    return " ".join(str(exc).split()) or type(exc).__name__


def console_main(prog: str) -> Callable[[F], F]:
    """Wrap a console script's ``main`` so bad input gets ``prog: error: ...`` and status 2."""
    def wrap(main: F) -> F:
        @functools.wraps(main)
        def run(*args: Any, **kwargs: Any) -> Any:
            try:
                return main(*args, **kwargs)
            except INPUT_ERRORS as exc:
                print(f"{prog}: error: {one_line(exc)}", file=sys.stderr)
                return 2
        return run  # type: ignore[return-value]
    return wrap
