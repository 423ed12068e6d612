"""A command line derived from a dataclass: one ``--field-name`` option per field.

Standard library only, so that every package of the project that has a command line (the
trainer, the surrogate, MACBF, the benchmarks) can build it with this. The dataclass is the
single source of each option's default and one-line doc; nothing restates them::

    @dataclass
    class Config:
        steps: int = 100  # [updates] how many to take
        net_arch: tuple[int, ...] = field(
            default=(64, 64),
            metadata=option("hidden layer sizes", parse=comma_ints, show=",".join),
        )

    parser = argparse.ArgumentParser()
    add_arguments(parser, Config)
    config = from_args(Config, parser.parse_args())

The doc of a field is its ``option(help=...)``, else the comment on the line of its
definition. Each type gets its syntax:

* ``bool``: ``--x`` / ``--no-x``;
* ``Literal[...]``: one of its values (``choices``);
* ``tuple[T, ...]``: several values (``--agent-counts 8 32``);
* ``T | None``: a ``T`` (``None`` is the default's way to say "not set");
* a nested dataclass: its own fields, as options of the same parser;
* anything else (``int``, ``float``, ``str``, ``Path``): ``T(text)``.

:func:`option` changes a field's spelling (``flag``), syntax (``parse``, ``metavar``), the
display of its default (``show``), takes the default from an environment variable (``env``),
turns a bool's flag into its negation (``invert``: ``--slow`` for ``fast``) or keeps a field
off the command line (``cli=False``; an ``env`` still applies).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import io
import os
import tokenize
import types
import typing
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

C = TypeVar("C")

_NESTED = "."  # separates a nested dataclass field from its own fields in argparse dests


def option(
    help: str = "",
    *,
    flag: str | None = None,
    parse: Callable[[str], Any] | None = None,
    show: Callable[[Any], str] | None = None,
    metavar: str | None = None,
    env: str | None = None,
    invert: bool = False,
    cli: bool = True,
) -> dict[str, Any]:
    """The ``metadata`` of a dataclass field that sets how its option looks and parses."""
    return {
        "help": help,
        "flag": flag,
        "parse": parse,
        "show": show,
        "metavar": metavar,
        "env": env,
        "invert": invert,
        "cli": cli,
    }


def comma_ints(text: str) -> tuple[int, ...]:
    """``"256,256"`` -> ``(256, 256)``."""
    try:
        return tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected integers separated by commas, got {text!r}"
        ) from None


def comma_list(values: Sequence[Any]) -> str:
    """``(256, 256)`` -> ``"256,256"`` (the display of a :func:`comma_ints` default)."""
    return ",".join(str(v) for v in values)


def add_arguments(parser: argparse.ArgumentParser, cls: type[Any], prefix: str = "") -> None:
    """Add one option per field of the dataclass ``cls`` (and of its nested dataclasses)."""
    hints = typing.get_type_hints(cls)
    comments = field_comments(cls)
    for f in dataclasses.fields(cls):
        meta = {**option(), **f.metadata}
        tp = hints[f.name]
        dest = prefix + f.name
        if dataclasses.is_dataclass(tp):
            add_arguments(parser, tp, prefix=dest + _NESTED)  # type: ignore[arg-type]
            continue
        if not meta["cli"]:
            continue
        default = _default(f, meta)
        flag = meta["flag"] or "--" + f.name.replace("_", "-")
        doc = meta["help"] or comments.get(f.name, "")
        base, variadic, choices = _shape(tp)
        if base is bool and not variadic:
            if meta["show"] is not None or default is None:
                state = _show(f, meta, default)
            else:
                state = "on" if default != meta["invert"] else "off"
            parser.add_argument(
                flag,
                "--no-" + flag.removeprefix("--"),
                dest=dest,
                action=_Toggle,
                default=default,
                invert=meta["invert"],
                help=_help(doc, state),
            )
            continue
        convert = meta["parse"] or base
        if convert in (None, dict, list, typing.Any) or typing.get_origin(convert) is not None:
            raise TypeError(
                f"{cls.__name__}.{f.name}: no command-line syntax for type {tp!r}; give it "
                f"option(parse=...) or option(cli=False)"
            )
        if meta["env"]:
            shown = f"${meta['env']}, else {_show(f, meta, _field_default(f))}"
        else:
            shown = _show(f, meta, default)
        parser.add_argument(
            flag,
            dest=dest,
            type=convert,
            default=default,
            choices=choices,
            nargs="+" if variadic and meta["parse"] is None else None,
            metavar=meta["metavar"] or (None if choices else flag[2:].upper().replace("-", "_")),
            help=_help(doc, shown),
        )


def from_args(cls: type[C], namespace: argparse.Namespace, prefix: str = "") -> C:
    """Build ``cls`` from the options :func:`add_arguments` added and ``namespace`` holds."""
    hints = typing.get_type_hints(cls)
    kwargs: dict[str, Any] = {}
    for f in dataclasses.fields(cls):  # type: ignore[arg-type]
        meta = {**option(), **f.metadata}
        tp = hints[f.name]
        dest = prefix + f.name
        if dataclasses.is_dataclass(tp):
            kwargs[f.name] = from_args(tp, namespace, prefix=dest + _NESTED)  # type: ignore[arg-type]
            continue
        if not meta["cli"]:
            if meta["env"] and meta["env"] in os.environ:
                kwargs[f.name] = os.environ[meta["env"]]
            continue
        value = getattr(namespace, dest)
        if isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def parse(
    cls: type[C], argv: Sequence[str] | None = None, **parser_kwargs: Any
) -> tuple[C, argparse.Namespace]:
    """Parse ``argv`` into ``cls``; also the namespace, for options added beside the fields."""
    parser = argparse.ArgumentParser(**parser_kwargs)
    add_arguments(parser, cls)
    namespace = parser.parse_args(argv)
    return from_args(cls, namespace), namespace


def field_comments(cls: type[Any]) -> dict[str, str]:
    """The comment on the line of each field's definition, for ``cls`` and its bases."""
    comments: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        if not dataclasses.is_dataclass(klass):
            continue
        try:
            source = inspect.getsource(klass)
        except (OSError, TypeError):  # no source (built in a REPL, a zip without .py)
            continue
        comments.update(_comments_of(source))
    return comments


def _comments_of(source: str) -> dict[str, str]:
    """``{field: comment}`` of the class body in ``source``: the first comment on the logical
    line that starts with ``name:`` at the body's indentation."""
    found: dict[str, str] = {}
    body_indent: int | None = None  # the column of the class body's statements
    current: str | None = None
    start_of_line = True
    previous: tokenize.TokenInfo | None = None
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type in (tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
            if tok.type == tokenize.INDENT and body_indent is None:
                body_indent = len(tok.string)
            current, start_of_line = None, True
            continue
        if tok.type == tokenize.NL or (tok.type == tokenize.COMMENT and current is None):
            continue
        if tok.type == tokenize.COMMENT and current is not None:
            found.setdefault(current, tok.string.lstrip("#").strip())
            continue
        if start_of_line and tok.type == tokenize.NAME and tok.start[1] == body_indent:
            previous = tok
        elif previous is not None and tok.string == ":":
            current = previous.string
            previous = None
        else:
            previous = None
        start_of_line = False
    return found


class _Toggle(argparse.Action):
    """``--x`` / ``--no-x``; with ``invert`` the flag sets the field to False."""

    def __init__(self, option_strings: list[str], dest: str, invert: bool = False, **kw: Any):
        super().__init__(option_strings, dest, nargs=0, **kw)
        self.invert = invert

    def __call__(self, parser: Any, namespace: Any, values: Any, option: Any = None) -> None:
        positive = not str(option).startswith("--no-")
        setattr(namespace, self.dest, positive != self.invert)


def _shape(tp: Any) -> tuple[Any, bool, tuple[Any, ...] | None]:
    """(element type, variadic tuple?, choices) of a field annotation."""
    origin = typing.get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        members = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(members) == 1:
            return _shape(members[0])
        return tp, False, None  # several types: needs option(parse=...)
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            base, _, choices = _shape(args[0])
            return base, True, choices
        return tp, False, None
    if origin is typing.Literal:
        values = typing.get_args(tp)
        return type(values[0]), False, values
    return tp, False, None


def _field_default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _default(f: dataclasses.Field[Any], meta: dict[str, Any]) -> Any:
    if meta["env"] and meta["env"] in os.environ:
        return os.environ[meta["env"]]  # a string: argparse runs it through ``type``
    return _field_default(f)


def _show(f: dataclasses.Field[Any], meta: dict[str, Any], value: Any) -> str:
    if meta["show"] is not None:
        return str(meta["show"](value))
    if value is None:
        return "unset"
    if isinstance(value, tuple):
        return " ".join(str(v) for v in value) or "none"
    return str(value)


def _help(doc: str, shown: str) -> str:
    text = f"{doc} (default: {shown})" if doc else f"default: {shown}"
    return text.replace("%", "%%")


__all__ = [
    "add_arguments",
    "comma_ints",
    "comma_list",
    "field_comments",
    "from_args",
    "option",
    "parse",
]
