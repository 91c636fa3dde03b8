"""Config fields that carry their command-line facts.

A run config (the trainers' in :mod:`semkp_rs.training.configs`, the renderers'
:class:`~semkp_rs.render.synthesis.SynthesisConfig` and
:class:`~semkp_rs.datasets.class_renders.ClassRenderConfig`) declares each field with
:func:`option`: its default and its help text, and where the command line needs more, how the
option is spelled and read. :mod:`semkp_rs.cli.options` turns those fields into ``argparse``
options and the parsed options back into the config, so each option is written once, here.

The metadata keys (:data:`CLI_KEYS`):

- ``help``: what the option does, without its default (the CLI appends ``(default X)``);
- ``flag``: the option's name when it is not ``--`` + the field's name with dashes
  (``--photo-prob`` for ``background_photo_prob``, ``--dataset`` for ``datasets``);
- ``choices``: the values allowed;
- ``action``: ``"store_false"`` (a flag that turns a ``True`` default off: ``--no-pretrained``),
  ``"boolean"`` (a ``--x`` / ``--no-x`` pair: ``--robust``, ``--no-robust``) or ``"append"``
  (repeatable, one list item each: ``--dataset a --dataset b``);
- ``alias``: ``(flag, value, help)``, a second option that sets the field to ``value``
  (``--no-hypotheses`` for ``hypotheses=0``);
- ``metavar``: the option's placeholder in the help (default: its name in capitals);
- ``parse``: a text parser of :data:`semkp_rs.cli.options.PARSERS` that reads the option's text
  when the config is built: ``"weights"`` (``0.6,0.4``: one finite number per item of the field
  named by ``per``), ``"range"`` (``lo:hi``, written as ``form`` says), ``"intrinsics"``
  (``fx,fy,cx,cy``);
- ``per``, ``form``: the ``weights`` parser's list field, the ``range`` parser's wording;
- ``default_help``: how the help states a default that is not one value (``--like's, else
  LM-O's``, ``torch's``); such an option defaults to nothing given, and a config built without
  it keeps its own default;
- ``type``: the option's type where the annotation does not say it (one of ``int``, ``float``,
  ``str``; by default the annotation's, with ``None`` left out).

Nothing here imports torch or argparse: a config module stays importable without either.
"""

from __future__ import annotations

from dataclasses import MISSING, field
from typing import Any

#: The metadata keys :func:`option` accepts beside ``help``.
CLI_KEYS = ("flag", "choices", "action", "alias", "metavar", "parse", "per", "form", "default_help", "type")


def option(default: Any = MISSING, help: str = "", *, factory: Any = MISSING, **cli: Any) -> Any:
    """A dataclass field with ``default`` (or ``factory``, a default factory), its ``help`` text
    and the command-line facts ``cli`` (keys of :data:`CLI_KEYS`) in its metadata."""
    unknown = sorted(set(cli) - set(CLI_KEYS))
    if unknown:
        raise TypeError(f"unknown option metadata {unknown}; known: {', '.join(CLI_KEYS)}")
    if not help:
        raise TypeError("an option needs its help text")
    return field(default=default, default_factory=factory, metadata={"help": help, **cli})


__all__ = ["CLI_KEYS", "option"]
