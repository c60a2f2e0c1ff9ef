"""Named options as ``str`` enums whose unknown values raise a one-line error listing the choices."""

from __future__ import annotations

from enum import StrEnum

from .errors import InputError, shown


class Choice(StrEnum):
    """Base of tiltquad's option enums. ``Choice("bad")`` raises ``__error__`` (default
    :class:`~tiltquad.errors.InputError`): "unknown <__label__> 'bad'; choices: ...".
    ``__aliases__`` maps extra accepted strings to members' values."""

    @classmethod
    def _missing_(cls, value: object):
        aliases = getattr(cls, "__aliases__", {})
        if isinstance(value, str) and value in aliases:
            return cls(aliases[value])
        label = getattr(cls, "__label__", cls.__name__)
        choices = ", ".join([repr(m.value) for m in cls] + [repr(a) for a in aliases])
        raise getattr(cls, "__error__", InputError)(f"unknown {label} {shown(value)}; choices: {choices}")
