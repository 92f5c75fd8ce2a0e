"""What the Hydra apps share: where their configs live, their schemas, and how a bad config is
reported (one line naming the key, the value and the type it should have; no traceback)."""

from __future__ import annotations

import dataclasses
import difflib
import os
import re
import sys
import traceback
import types
import typing
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

from hydra.errors import CompactHydraException
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

from dogbo.apps import _schema

_schema.register()

#: a config or override error exits with this status (argparse's for usage errors); a failed job with 1
USAGE_ERROR = 2


def config_dir() -> str:
    try:
        path = Path(str(resources.files("dogbo.conf")))
        if path.is_dir():
            return str(path)
    except ModuleNotFoundError:
        pass
    return str(Path(__file__).resolve().parents[2] / "conf")


_UNIONS = (typing.Union, types.UnionType)


def describe_type(hint: Any) -> str:
    """``int`` -> 'an integer', ``list[float] | None`` -> 'a list of numbers, or null', ..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in _UNIONS:
        rest = [describe_type(a) for a in args if a is not type(None)]
        return " or ".join(rest) + (", or null" if type(None) in args else "")
    plural = {"an integer": "integers", "a number": "numbers", "a string": "strings", "true or false": "booleans"}
    if origin in (list, tuple):
        return "a list of " + (plural.get(describe_type(args[0]), "values") if args else "values")
    if origin is dict:
        return "a mapping to " + (plural.get(describe_type(args[1]), "values") if len(args) == 2 else "values")
    if dataclasses.is_dataclass(hint):
        return "a group of settings"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(hint, "a value")


def _schema_type(schema: type, full_key: str) -> tuple[bool, Any]:
    """``(found, type hint)`` of ``full_key`` (``map.grid_size``, ``params[1]``) in a schema dataclass."""
    hint: Any = schema
    for part in re.findall(r"[^.\[\]]+|\[\d+\]", full_key):
        while typing.get_origin(hint) in _UNIONS:  # X | None -> X
            hint = next(a for a in typing.get_args(hint) if a is not type(None))
        origin, args = typing.get_origin(hint), typing.get_args(hint)
        if dataclasses.is_dataclass(hint):
            hints = typing.get_type_hints(hint)
            if part not in hints:
                return False, None
            hint = hints[part]
        elif origin is dict and len(args) == 2:
            hint = args[1]
        elif origin in (list, tuple) and args and part.startswith("["):
            hint = args[0]
        else:
            return False, None
    return True, hint


def _override(ex: Exception) -> str | None:
    """The override an error names (``runs=abc``), if it names one."""
    m = re.search(r"\+?([\w.\[\]/-]+=\S*)", str(ex))
    return m.group(1) if m else None


def config_error(prog: str, ex: CompactHydraException, schema: type) -> str:
    """The message of a composition error: one line for a bad value or an unknown key, else Hydra's."""
    cause = ex.__cause__
    if isinstance(cause, ValidationError) and cause.full_key:
        key = cause.full_key
        found, hint = _schema_type(schema, key)
        expected = describe_type(hint) if found else "another type"
        value = cause.value
        if value is None:
            given = _override(ex)
            value = given.split("=", 1)[1] if given else None
        return f"{prog}: error: {key} must be {expected}; got {value!r}"
    if isinstance(cause, (ConfigKeyError, ConfigAttributeError)) and cause.full_key:
        key = cause.full_key
        parent, _, name = key.rpartition(".")
        found, hint = _schema_type(schema, parent) if parent else (True, schema)
        if found and dataclasses.is_dataclass(hint):  # a typed section: the key is a typo
            close = difflib.get_close_matches(name, list(typing.get_type_hints(hint)), n=1)
            mean = f" (did you mean {parent + '.' if parent else ''}{close[0]}?)" if close else ""
            return f"{prog}: error: there is no setting {key}{mean}; `{prog} --help` lists them"
        given = _override(ex)  # a free-form section (method.options, ...): a new key needs +
        plus = f"; to add it: +{given}" if given else ""
        return f"{prog}: error: there is no setting {key}{plus}"
    text = str(ex)
    if isinstance(cause, OmegaConfBaseException):
        text += os.linesep + str(cause)
    return text


def _job_traceback(ex: BaseException) -> str | None:
    """A failed job's traceback from the job's own code on (Hydra's frames stripped, as Hydra
    does); None if the error came before any job (Hydra refused the command line)."""
    tb = ex.__traceback__
    while tb is not None and tb.tb_frame.f_code.co_name != "run_job":
        tb = tb.tb_next
    if tb is None or tb.tb_next is None:
        return None
    return (
        "Traceback (most recent call last):\n"
        + "".join(traceback.format_list(traceback.extract_tb(tb.tb_next)))
        + "".join(traceback.format_exception_only(ex)).rstrip()
    )


def run_app(prog: str, hydra_main: Callable[[], Any], schema: type) -> None:
    """Run a ``@hydra.main`` function; a bad override or config exits with one line on stderr.

    Hydra prints a composition error over several lines (the override, OmegaConf's message, the
    key, the schema's class) and hints at ``HYDRA_FULL_ERROR``; here it is one line, e.g.
    ``dogbo-run: error: runs must be an integer; got 'abc'``. Other composition errors (an
    unknown config group option: Hydra's "Available options" list) keep Hydra's text. A user who
    sets ``HYDRA_FULL_ERROR=1`` gets Hydra's full tracebacks, as usual.
    """
    if os.environ.get("HYDRA_FULL_ERROR"):
        hydra_main()
        return
    os.environ["HYDRA_FULL_ERROR"] = "1"  # let Hydra raise instead of printing, to print it here
    try:
        hydra_main()
    except BrokenPipeError:  # the output went to a reader that quit early (``--help | head``)
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        sys.exit(1)
    except CompactHydraException as ex:
        print(config_error(prog, ex, schema), file=sys.stderr)
        sys.exit(USAGE_ERROR)
    except Exception as ex:
        text = _job_traceback(ex)
        if text is None:  # before any job: a usage error (``--cfg`` with ``-m``, ...)
            print(f"{prog}: error: {ex} (HYDRA_FULL_ERROR=1 shows the traceback)", file=sys.stderr)
            sys.exit(USAGE_ERROR)
        print(text, file=sys.stderr)  # a job failed: its traceback, as Hydra prints it
        sys.exit(1)
    finally:
        os.environ.pop("HYDRA_FULL_ERROR", None)
