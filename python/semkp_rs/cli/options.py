"""Command-line options generated from a run config's fields.

A config field declared with :func:`semkp_rs.config_fields.option` carries its help text and, where
needed, its flag, choices, action and text parser. :func:`add_config_args` adds one ``argparse``
option per field of a config class — the flag ``--`` + the field's name with dashes unless the
field names its own, the type from the annotation (``int | None`` → ``int``), the default from the
field, the help from the metadata with ``(default X)`` appended — except the fields a command
excludes (options it does not offer, or parses itself). :func:`config_from_args` builds the config
from the parsed options: an option left out keeps the config's default, a ``parse`` option's text
is read by its :data:`PARSERS` entry (a :class:`UsageError` naming the option when it cannot be),
and the config's own ``__post_init__`` refuses a bad value naming the field (a trainer config's
``InvalidParameterError``, a render config's ``RenderError``). Either ends a command with one line
and exit status 2.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import MISSING, Field, fields
from typing import Any

from semkp_rs.cli.common import parse_floats, parse_intrinsics, parse_pair

#: Annotation names that give an option's type.
_SCALARS = {"int": int, "float": float, "str": str}
#: The namespace attribute where :func:`add_config_args` notes which fields got options.
_GENERATED = "_config_fields"


def _weights(text: str, f: Field, values: dict) -> list[float]:
    """``0.6,0.4``: one finite number per item of the field ``per`` names (already read)."""
    items = values.get(f.metadata["per"])
    n = 1 if items is None or isinstance(items, str) else len(items)
    return [float(w) for w in parse_floats(text, (n,), flag_of(f))]


def _range(text: str, f: Field, values: dict) -> tuple[float, float] | None:
    """``lo:hi`` (empty: not given)."""
    return parse_pair(text, f"{flag_of(f)} ({f.metadata['form']})") if text else None


def _intrinsics(text: str, f: Field, values: dict) -> list | None:
    """``fx,fy,cx,cy`` → K as nested lists (empty: not given)."""
    return parse_intrinsics(text).tolist() if text else None


#: ``parse`` metadata → the function ``(text, field, values read so far) → value`` (None: as if
#: the option were not given).
PARSERS: dict[str, Callable[[str, Field, dict], Any]] = {
    "weights": _weights,
    "range": _range,
    "intrinsics": _intrinsics,
}


def flag_of(f: Field) -> str:
    """The option of field ``f``: its ``flag`` metadata, else ``--`` + its name with dashes."""
    return f.metadata.get("flag", "--" + f.name.replace("_", "-"))


def option_fields(cls, exclude=()) -> list[Field]:
    """The fields of config class ``cls`` that get an option: all but those in ``exclude``. A name
    that is not a field, or a chosen field without help text, is a :class:`TypeError` (a mistake in
    the code, not the user's)."""
    unknown = sorted(set(exclude) - {f.name for f in fields(cls)})
    if unknown:
        raise TypeError(f"{cls.__name__} has no fields {unknown}")
    chosen = [f for f in fields(cls) if f.name not in exclude]
    bare = [f.name for f in chosen if not f.metadata.get("help")]
    if bare:
        raise TypeError(f"{cls.__name__} fields {bare} have no help text: declare them with option()")
    return chosen


def field_default(f: Field) -> Any:
    """The field's default (a factory's product), or :data:`dataclasses.MISSING`."""
    if f.default is not MISSING:
        return f.default
    return f.default_factory() if f.default_factory is not MISSING else MISSING


def option_type(f: Field) -> type:
    """The type an option's text converts to: the ``type`` metadata, else the annotation's one
    scalar type with ``None`` left out (annotations are strings under ``from __future__ import
    annotations``: read, not evaluated, so ``int | None`` works on Python 3.9)."""
    if "type" in f.metadata:
        return f.metadata["type"]
    if "parse" in f.metadata:
        return str
    text = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    parts = [p.strip() for p in text.split("|") if p.strip() != "None"]
    if len(parts) != 1 or parts[0] not in _SCALARS:
        raise TypeError(f"field {f.name} ({text}) needs a type, parse or action to be an option")
    return _SCALARS[parts[0]]


def _shown(value) -> str:
    """A default as the help shows it (``0.001``, ``20``, ``hourglass``)."""
    return f"{value:g}" if isinstance(value, float) else str(value)


def option_help(f: Field) -> str:
    """The option's help: the field's text with its default, ``(default X)``; the
    ``default_help`` wording where the default is not one value; nothing for a flag, a
    repeatable or a required option, or a default of None."""
    text, default = f.metadata["help"], field_default(f)
    if "default_help" in f.metadata:
        text += f" (default: {f.metadata['default_help']})"
    elif not (default is MISSING or default is None or f.metadata.get("action")):
        text += f" (default {_shown(default)})"
    return text.replace("%", "%%")  # argparse formats help with %


def argparse_options(f: Field) -> dict:
    """The keyword arguments of ``add_argument`` for field ``f``."""
    meta, default = f.metadata, field_default(f)
    kw: dict = {"dest": f.name, "help": option_help(f)}
    action = meta.get("action")
    if action == "store_false":
        if default is not True:
            raise TypeError(f"field {f.name}: a store_false flag needs the default True")
        return {**kw, "action": "store_false"}
    if action == "boolean":
        if not isinstance(default, bool):
            raise TypeError(f"field {f.name}: a --x / --no-x pair needs a default True or False")
        return {**kw, "action": argparse.BooleanOptionalAction, "default": default}
    if action not in (None, "append"):
        raise TypeError(f"field {f.name}: unknown action {action!r}")
    if "choices" in meta:
        kw["choices"] = meta["choices"]
    else:
        kw["metavar"] = meta.get("metavar", flag_of(f).lstrip("-").replace("-", "_").upper())
    kw["type"] = meta.get("type", str) if action == "append" else option_type(f)
    if action:
        kw["action"] = action
    if default is MISSING:
        kw["required"] = True
    # Without the option the value is None, and the config keeps its own default: a repeatable
    # option must not append to a shared default, and a parsed or described default is the config's.
    keeps_own = default is MISSING or action or "parse" in meta or "default_help" in meta
    kw["default"] = None if keeps_own else default
    return kw


def add_config_args(parser: argparse.ArgumentParser, cls, exclude=()) -> None:
    """One option on ``parser`` per field of config class ``cls`` (:func:`option_fields`), in the
    fields' order; :func:`config_from_args` builds ``cls`` from what they parse."""
    chosen = option_fields(cls, exclude)
    for f in chosen:
        parser.add_argument(flag_of(f), **argparse_options(f))
        if "alias" in f.metadata:
            # The field's own option came first: its default is the value without either.
            flag, value, text = f.metadata["alias"]
            parser.add_argument(flag, dest=f.name, action="store_const", const=value, help=text)
    noted = {**(parser.get_default(_GENERATED) or {}), cls: tuple(f.name for f in chosen)}
    parser.set_defaults(**{_GENERATED: noted})


def config_from_args(cls, args: argparse.Namespace, base: dict | None = None, **overrides):
    """The config ``cls`` from the options :func:`add_config_args` added for it: each given
    option's value (a ``parse`` option's text read by :data:`PARSERS`), over ``base`` (e.g. what
    a dataset says), under ``overrides`` (the fields a command parses itself); a field whose option
    was not given keeps the config's default. The config checks the values when it is made."""
    generated = getattr(args, _GENERATED, {}).get(cls)
    if generated is None:
        raise TypeError(f"no options of {cls.__name__} were added to this command")
    by_name = {f.name: f for f in fields(cls)}
    values = dict(base or {})
    for name in generated:
        value = getattr(args, name)
        if name in overrides or value is None:
            continue
        f = by_name[name]
        if "parse" in f.metadata:
            value = PARSERS[f.metadata["parse"]](value, f, {**values, **overrides})
            if value is None:
                continue
        values[name] = value
    return cls(**{**values, **overrides})


__all__ = [
    "PARSERS", "add_config_args", "argparse_options", "config_from_args", "field_default", "flag_of",
    "option_fields", "option_help", "option_type",
]  # fmt: skip
