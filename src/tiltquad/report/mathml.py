"""LaTeX -> MathML (latex2mathml) for the page; browsers render MathML natively, no script needed."""

from __future__ import annotations

import functools
import html
import re

import latex2mathml.converter

__all__ = ["to_mathml", "inline_markdown"]

_MI = re.compile(r'<mi mathvariant="(bold|bold-italic)">([^<]*)</mi>')
_ENTITY = re.compile(r"&#x([0-9A-Fa-f]+);")


def _math_alnum(ch: str, variant: str) -> str:
    """The Unicode mathematical alphanumeric for ``ch`` (MathML Core renders ``mathvariant`` only
    as "normal", so bold vectors are spelled with these code points)."""
    c = ord(ch)
    if variant == "bold":
        if 0x41 <= c <= 0x5A:
            return chr(0x1D400 + c - 0x41)
        if 0x61 <= c <= 0x7A:
            return chr(0x1D41A + c - 0x61)
        if 0x3B1 <= c <= 0x3C9:
            return chr(0x1D6C2 + c - 0x3B1)
    else:
        if 0x41 <= c <= 0x5A:
            return chr(0x1D468 + c - 0x41)
        if 0x61 <= c <= 0x7A:
            return chr(0x1D482 + c - 0x61)
        if 0x3B1 <= c <= 0x3C9:
            return chr(0x1D736 + c - 0x3B1)
    return ch


def _bold(m: re.Match) -> str:
    variant, text = m.group(1), _ENTITY.sub(lambda e: chr(int(e.group(1), 16)), m.group(2))
    if len(text) != 1:
        return m.group(0)
    return f'<mi mathvariant="normal">{_math_alnum(text, variant)}</mi>' if variant == "bold" else \
        f"<mi>{_math_alnum(text, variant)}</mi>"


@functools.lru_cache(maxsize=512)
def to_mathml(latex: str, *, display: bool = False) -> str:
    """MathML markup for a LaTeX formula (``display`` for a block equation)."""
    out = latex2mathml.converter.convert(latex, display="block" if display else "inline")
    return _MI.sub(_bold, out)


_SPAN = re.compile(r"\$([^$]+)\$|`([^`]+)`")


def inline_markdown(text: str) -> str:
    """HTML for a table cell written in Markdown: ``$...$`` math and ```code``` spans; everything
    else escaped."""
    out, pos = [], 0
    for m in _SPAN.finditer(text):
        out.append(html.escape(text[pos:m.start()]))
        if m.group(1) is not None:
            out.append(to_mathml(m.group(1)))
        else:
            out.append(f"<code>{html.escape(m.group(2))}</code>")
        pos = m.end()
    out.append(html.escape(text[pos:]))
    return "".join(out)
