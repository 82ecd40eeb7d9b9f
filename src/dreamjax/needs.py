"""Optional terms and what they need, checked in one place (the model's loss terms in
``dream.losses``, the learners' reward terms in ``learn.common``).

A :class:`Term` is a config field that turns an optional part on; each of its needs is
a :class:`Need`, a condition on the config and, for the needs marked ``later``, on
something known only later (the recording, the dreaming model's config). One
:func:`check` raises a ``ValueError`` that names the field and the unmet need.
"""

from __future__ import annotations

import dataclasses
from typing import Callable


@dataclasses.dataclass(frozen=True)
class Need:
    """``ok(cfg, later) -> bool``; ``what`` it asks for; ``got(cfg, later) -> str``,
    what there is instead (None: say nothing more); ``later``: checked only once the
    later object is known, and its error starts with that object's name."""

    what: str
    ok: Callable
    got: Callable | None = None
    later: bool = False


@dataclasses.dataclass(frozen=True)
class Term:
    """An optional part: the dotted config ``field`` that turns it on (``on`` of its value:
    by default any value but 0 or false) and the names of the needs it has."""

    field: str
    needs: tuple[str, ...]
    on: Callable = bool

    def active(self, cfg) -> bool:
        return bool(self.on(value_of(cfg, self.field)))


def value_of(cfg, field: str):
    """The value of the dotted ``field`` of ``cfg``."""
    for part in field.split("."):
        cfg = getattr(cfg, part)
    return cfg


def check(cfg, terms, needs: dict, later=None, later_name: str = "") -> None:
    """Raise ValueError for the first active term of ``terms`` whose need (a key of
    ``needs``) ``cfg`` does not meet; needs marked ``later`` only when ``later`` is
    given, their message led by ``later_name``."""
    for term in terms:
        if not term.active(cfg):
            continue
        for name in term.needs:
            need = needs[name]
            if need.later and later is None:
                continue
            if need.ok(cfg, later):
                continue
            value = value_of(cfg, term.field)
            value = str(value).lower() if isinstance(value, bool) else f"{value:g}"
            lead = f"{later_name}: " if need.later and later_name else ""
            got = f"; got {need.got(cfg, later)}" if need.got else ""
            raise ValueError(f"{lead}{term.field}={value} needs {need.what}{got}")
