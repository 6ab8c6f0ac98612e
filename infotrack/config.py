"""Configuration loading and validation shared by every package.

Scenario files are TOML. Every reader declares the keys it accepts as ``Field`` rows; unknown keys,
missing required keys, wrong types and out-of-range values raise ``ConfigError``, whose message is
one line naming the file and the dotted key. CLIs turn ``UserError`` into that line and exit code 2.
"""

from __future__ import annotations

import argparse
import functools
import importlib
import logging
import math
import sys
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn

REQUIRED: Any = object()


class UserError(Exception):
    """A mistake the user can fix (bad flag, bad config, missing file, unreachable endpoint)."""


class ConfigError(UserError):
    """An invalid configuration value; the message names the file and the key."""


@dataclass(frozen=True)
class Field:
    """One accepted key of a TOML table: its type, default and allowed range."""

    name: str
    kind: type | tuple[type, ...]
    default: Any = REQUIRED
    lo: float | None = None
    hi: float | None = None
    choices: tuple[Any, ...] | None = None
    lo_open: bool = False
    hi_open: bool = False
    doc: str = ""


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into one-line ConfigError."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError(f"{p}: file not found")
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: TOML syntax error: {exc}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: cannot read: {exc}") from None


def _type_ok(value: Any, kind: type | tuple[type, ...]) -> bool:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    if isinstance(value, bool) and bool not in kinds:
        return False
    if float in kinds and isinstance(value, int) and not isinstance(value, bool):
        return True
    return isinstance(value, kinds)


def _kind_name(kind: type | tuple[type, ...]) -> str:
    kinds = kind if isinstance(kind, tuple) else (kind,)
    names = {
        float: "a number",
        int: "an integer",
        str: "a string",
        bool: "true/false",
        list: "an array",
        dict: "a table",
    }
    return " or ".join(names.get(k, k.__name__) for k in kinds)


def check_value(value: Any, field: Field, where: str) -> Any:
    """Validate one value against its field; return it (ints promoted to float for float fields)."""
    key = f"{where}.{field.name}" if where else field.name
    if not _type_ok(value, field.kind):
        raise ConfigError(f"key '{key}': expected {_kind_name(field.kind)}, got {value!r}")
    if isinstance(value, float | int) and not isinstance(value, bool):
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"key '{key}': must be finite, got {value!r}")
        if field.lo is not None and (value < field.lo or (field.lo_open and value == field.lo)):
            op = ">" if field.lo_open else ">="
            raise ConfigError(f"key '{key}': must be {op} {field.lo}, got {value!r}")
        if field.hi is not None and (value > field.hi or (field.hi_open and value == field.hi)):
            op = "<" if field.hi_open else "<="
            raise ConfigError(f"key '{key}': must be {op} {field.hi}, got {value!r}")
        kinds = field.kind if isinstance(field.kind, tuple) else (field.kind,)
        if float in kinds and int not in kinds:
            value = float(value)
    if field.choices is not None and value not in field.choices:
        allowed = ", ".join(repr(c) for c in field.choices)
        raise ConfigError(f"key '{key}': must be one of {allowed}, got {value!r}")
    return value


def read_table(
    table: Mapping[str, Any] | None,
    fields: Sequence[Field],
    where: str,
    *,
    allow_extra: Sequence[str] = (),
) -> dict[str, Any]:
    """Validate a TOML table against its fields; defaults fill what is absent.

    ``where`` is the dotted path of the table (e.g. ``camera``); ``allow_extra`` names sub-keys that
    another reader validates (they are passed through untouched).
    """
    table = {} if table is None else table
    if not isinstance(table, Mapping):
        raise ConfigError(f"key '{where}': expected a table, got {table!r}")
    known = {f.name for f in fields} | set(allow_extra)
    for key in table:
        if key not in known:
            dotted = f"{where}.{key}" if where else key
            allowed = ", ".join(sorted(known))
            raise ConfigError(f"unknown key '{dotted}' (allowed here: {allowed})")
    out: dict[str, Any] = {}
    for f in fields:
        if f.name in table:
            out[f.name] = check_value(table[f.name], f, where)
        elif f.default is REQUIRED:
            dotted = f"{where}.{f.name}" if where else f.name
            raise ConfigError(f"missing required key '{dotted}'")
        else:
            out[f.name] = f.default
    for key in allow_extra:
        if key in table:
            out[key] = table[key]
    return out


def in_file(path: str | Path, func: Callable[[], Any]) -> Any:
    """Run a reader, prefixing any ConfigError with the file name."""
    try:
        return func()
    except ConfigError as exc:
        msg = str(exc)
        prefix = f"{path}: "
        raise ConfigError(msg if msg.startswith(prefix) else prefix + msg) from None


def cli_entry(main: Callable[[Sequence[str] | None], int | None]) -> Callable[..., int]:
    """Wrap a CLI main: a UserError becomes one line on stderr and exit code 2, no traceback."""

    @functools.wraps(main)
    def wrapper(argv: Sequence[str] | None = None) -> int:
        try:
            rc = main(argv)
        except UserError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        except KeyboardInterrupt:
            logging.getLogger(__name__).warning("interrupted")
            return 130
        return 0 if rc is None else int(rc)

    return wrapper


class OneLineArgumentParser(argparse.ArgumentParser):
    """argparse that reports a bad flag as one line (no usage dump) with exit code 2."""

    def error(self, message: str) -> NoReturn:
        self.exit(2, f"error: {self.prog}: {message} (see --help)\n")


def subcommand_cli(
    prog: str, description: str, modules: Sequence[str]
) -> Callable[[Sequence[str] | None], int]:
    """Build a console-script main from subcommand modules.

    Each module exposes ``add_parser(subparsers)``, which registers its parser(s) and sets ``func``
    (called with the parsed namespace; returns an exit code or None).
    """

    def build_parser() -> argparse.ArgumentParser:
        parser = OneLineArgumentParser(prog=prog, description=description)
        parser.add_argument("-v", "--verbose", action="store_true", help="debug logging")
        sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
        for name in modules:
            importlib.import_module(name).add_parser(sub)
        return parser

    @cli_entry
    def main(argv: Sequence[str] | None = None) -> int | None:
        args = build_parser().parse_args(argv)
        logging.basicConfig(
            level=logging.DEBUG if args.verbose else logging.INFO,
            format="%(levelname)s %(name)s: %(message)s",
        )
        return args.func(args)

    main.build_parser = build_parser  # type: ignore[attr-defined]
    return main
