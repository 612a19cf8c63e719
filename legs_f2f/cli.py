"""Command-line flags generated from a command's config dataclass (one source for both).

Each init field of a frozen dataclass becomes ``--field-name`` (or ``metadata["flag"]``, or an
optional positional argument with ``metadata["positional"]``), with ``metadata["help"]`` and
``metadata["choices"]`` (the help ends with the default unless it names its own with
``default:``); its type says how the text is read::

    int, float, str, Path        as is
    X | None                     X, default None
    tuple[str, ...] / [float]    comma-separated: a,b,c
    bool                         --name / --no-name

The parsed namespace is turned back into the config with :func:`config_from_args`, so the
config's own ``__post_init__`` checks every value and a field added to the config is a flag.
"""

from __future__ import annotations

import argparse
import dataclasses
import types
import typing
from pathlib import Path


class CliError(ValueError):
    """A config field whose type has no command-line form."""


def _parser_for(tp: object, name: str):
    """(type callable, nargs-free) for one field type."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(args) != 1:
            raise CliError(f"field {name!r}: only X | None unions have a command-line form")
        return _parser_for(args[0], name)
    if origin is tuple:
        item = typing.get_args(tp)[0]
        conv = _parser_for(item, name)

        def split(text: str) -> tuple:
            return tuple(conv(x.strip()) for x in text.split(",") if x.strip())

        split.__name__ = f"comma-separated {conv.__name__} list"
        return split
    if tp in (int, float, str, Path):
        return tp
    raise CliError(f"field {name!r}: type {tp!r} has no command-line form")


def add_config_args(parser: argparse.ArgumentParser, cls: type, skip: tuple[str, ...] = ()) -> None:
    """Add one flag per init field of dataclass ``cls`` (except ``skip``) to ``parser``."""
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if not f.init or f.name in skip:
            continue
        flag = f.metadata.get("flag", "--" + f.name.replace("_", "-"))
        positional = bool(f.metadata.get("positional", False))
        default = f.default
        if default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        if default is dataclasses.MISSING:
            raise CliError(f"field {f.name!r} of {cls.__name__} needs a default to be a flag")
        help_ = f.metadata.get("help", "")
        tp = hints[f.name]
        if tp is bool:
            parser.add_argument(
                flag,
                dest=f.name,
                action=argparse.BooleanOptionalAction,
                default=default,
                help=help_,
            )
            continue
        shown = ",".join(map(str, default)) if isinstance(default, tuple) else default
        suffix = f" (default: {shown})" if "default:" not in help_ else ""  # or it says its own
        if positional:
            parser.add_argument(
                f.name,
                nargs="?",
                type=_parser_for(tp, f.name),
                default=default,
                help=f"{help_}{suffix}" if help_ else None,
            )
            continue
        parser.add_argument(
            flag,
            dest=f.name,
            type=_parser_for(tp, f.name),
            default=default,
            choices=f.metadata.get("choices"),
            help=f"{help_}{suffix}" if help_ else None,
        )


def parse_config(parser: argparse.ArgumentParser, cls: type, argv: list[str] | None, **extra):
    """Parse ``argv`` into ``cls``; a bad flag or value raises ValueError with the message
    (argparse's own, or the config's check) instead of exiting.

    The parser must be made with ``exit_on_error=False``.
    """
    try:
        ns = parser.parse_args(argv)
    except argparse.ArgumentError as e:
        raise ValueError(str(e)) from None
    return config_from_args(cls, ns, **extra)


def config_from_args(cls: type, ns: argparse.Namespace, **extra: object):
    """``cls(**flags, **extra)`` from a namespace filled by :func:`add_config_args`."""
    kw = {f.name: getattr(ns, f.name) for f in dataclasses.fields(cls) if f.init and f.name in ns}
    kw.update(extra)
    return cls(**kw)
