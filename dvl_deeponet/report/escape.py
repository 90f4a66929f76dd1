"""Text into the report's outputs: every value the report reads from a store (a run's tags, params, names, notes) is
untrusted, so each output format gets its own escaping here, and the writers use nothing else.

The report composes plain text (table cells, captions, notes); a writer turns plain text into its format: `latex` for
table.tex, `markdown_cell` and `markdown_text` for table.md and README.md, `figure` for matplotlib's labels, `console`
for what is printed. Text the report itself composed in a format (a Markdown figure link, the bold setup warning, its
own values escaped inside) is a `Markdown` and is written as it is. The report writes no HTML; table.csv is quoted
by pandas' CSV writer.
"""

from __future__ import annotations

import re
import unicodedata

# Every character TeX gives a meaning in text: escaped so that no control sequence, group, math, alignment tab,
# comment, parameter, superscript (nor its ^^ character code), subscript or active character can be formed.
# < > | print as other glyphs in the default OT1 encoding; [ ] would be read as the optional argument of a
# preceding \\ (a table row's first cell).
LATEX_SPECIALS = {
    "\\": r"\textbackslash{}", "{": r"\{", "}": r"\}", "$": r"\$", "&": r"\&", "#": r"\#", "%": r"\%", "_": r"\_",
    "^": r"\textasciicircum{}", "~": r"\textasciitilde{}", "<": r"\textless{}", ">": r"\textgreater{}",
    "|": r"\textbar{}", "[": "{[}", "]": "{]}",
}
LATEX_SPECIAL = re.compile("|".join(map(re.escape, LATEX_SPECIALS)))
# The report's own symbols, as math (applied after escaping: these replacements are this module's, never a value's).
LATEX_SYMBOLS = (("R²", r"$R^2$"), ("±", r"$\pm$"), ("×", r"$\times$"), ("÷", r"$\div$"), ("≤", r"$\leq$"),
                 ("≥", r"$\geq$"), ("½", r"$\frac{1}{2}$"), ("−", r"$-$"), ("²", r"\textsuperscript{2}"))
# Markdown: what starts an inline construct (emphasis, code, link, image, raw HTML or autolink, entity,
# strikethrough, math) and the backslash that would escape the next character; an _ between two letters or digits
# never emphasizes, so names like v_pred stay as they read. In a table cell, | too: it would end the cell.
MARKDOWN_INLINE = r"[\\`*\[\]<~&$]|(?<![^\W_])_|_(?![^\W_])"
MARKDOWN_TEXT = re.compile(MARKDOWN_INLINE)
MARKDOWN_CELL = re.compile(rf"{MARKDOWN_INLINE}|\|")
# What opens a block where a paragraph begins: a heading, quote, bullet, thematic break or setext underline (its
# first character is escaped), an ordered list item (its delimiter is). A fence begins with ` or ~: escaped already.
MARKDOWN_BLOCK = re.compile(r"^(?:#{1,6}(?=\s|$)|>|[+\-](?=\s|$)|[-=]{3,}\s*$)")
MARKDOWN_ORDERED = re.compile(r"^(\d{1,9})([.)])(?=\s|$)")


def plain(text: object) -> str:
    """str(text) with every control or format character (a newline, an escape sequence's ESC, a bidi override) a
    space: each output keeps its lines and reads as it shows."""
    return "".join(" " if unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") else c for c in str(text))


def latex(text: object) -> str:
    """Plain text as LaTeX text: every special character escaped (LATEX_SPECIALS), then the report's symbols as
    math (LATEX_SYMBOLS), so e.g. `\\write18{x}` is typeset as those characters and ± still reads as ±."""
    escaped = LATEX_SPECIAL.sub(lambda m: LATEX_SPECIALS[m[0]], plain(text))
    for symbol, command in LATEX_SYMBOLS:
        escaped = escaped.replace(symbol, command)
    return escaped


def latex_label(text: str) -> str:
    """A \\label key: letters, digits and : . _ - only (anything else a -)."""
    return re.sub(r"[^A-Za-z0-9:._-]", "-", text)


class Markdown(str):
    """Text the report composed as Markdown (its own markup, every value in it escaped): written as it is."""


def markdown_cell(text: object) -> str:
    """Plain text as the inline Markdown of one table cell: one line, its | and every inline markup character
    escaped (MARKDOWN_CELL), so it is one cell and shows as its characters."""
    return MARKDOWN_CELL.sub(lambda m: f"\\{m[0]}", plain(text)).strip()


def markdown_text(text: object) -> str:
    """Plain text as one Markdown paragraph: one line, its inline markup escaped (MARKDOWN_TEXT; a | is text in a
    paragraph of one line, which no table's delimiter row follows), no heading, list or quote where it begins; a
    Markdown as it is."""
    if isinstance(text, Markdown):
        return str(text)
    inline = MARKDOWN_TEXT.sub(lambda m: f"\\{m[0]}", plain(text)).strip()
    if MARKDOWN_BLOCK.match(inline):
        return f"\\{inline}"
    return MARKDOWN_ORDERED.sub(r"\1\\\2", inline, count=1)


def figure(text: object) -> str:
    """Plain text as a matplotlib label: one line, every $ escaped, so no value is parsed as mathtext (whose
    syntax errors would end the report)."""
    return plain(text).replace("$", r"\$")


def console(text: object) -> str:
    """Text for the terminal: control characters (e.g. ESC of an escape sequence) shown escaped, not sent."""
    return "".join(c if c.isprintable() else c.encode("unicode_escape").decode("ascii") for c in str(text))


def shown(value: object, limit: int = 40) -> str:
    """A value read from a file, quoted for a one-line message (repr: control characters escaped), at most limit
    characters of it."""
    text = str(value)
    return repr(text[:limit] + "…" if len(text) > limit else text)
