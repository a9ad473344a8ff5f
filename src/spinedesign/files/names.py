"""Safe names: the one place where a trial, marker or study name becomes a
file name, a robot-model identifier, Markdown text or a spreadsheet cell.

Every writer goes through these functions, and the study refuses, when it
loads, two names that would become one (:func:`check_study_names`), so the
writers may take the clean names as unique.

* :func:`file_stem` -- a file or folder name component, safe on Linux,
  macOS and Windows: Unicode letters, marks and digits are kept (``前屈1`` and
  ``後屈1`` stay distinct), so are ``-``, ``_`` and ``.``; anything else
  (separators, spaces, control characters, ``:``) becomes ``_``.
* :func:`model_name` -- a link, joint, site, body or marker name that URDF
  (yourdfpy), MJCF (MuJoCo) and OpenSim all accept: the same characters.
  MuJoCo and yourdfpy take any string; OpenSim 4.6 refuses ``\\ * + /``,
  space, tab and newline in a component's name (measured with
  ``opensim.Marker().setName`` and ``finalizeFromProperties``), and its
  component paths give ``.`` and ``..`` a meaning.
* :func:`markdown_text` -- a name as literal Markdown text (tables included).
* :func:`text_cells` -- an openpyxl workbook's formula-looking cells back to text.
* :func:`csv_text` / :func:`csv_frame` -- a CSV cell (a table) that no
  spreadsheet runs as a formula; :func:`csv_value` undoes it on reading.
* :func:`unshowable` -- why a name cannot be shown on a terminal or in a
  file (a control character, a bidirectional override, a lone surrogate).

ASCII names made of letters, digits, ``-``, ``_`` and ``.`` (``T10``,
``SACR``, ``S1_bow``) map to themselves everywhere.
"""

from __future__ import annotations

import hashlib
import re
import unicodedata
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from spinedesign.errors import MarkerError, ProblemError

if TYPE_CHECKING:  # pandas is imported by the writers that pass frames
    import pandas as pd

#: A clean name is cut to at most this many UTF-8 bytes (about 100 ASCII
#: characters, 33 CJK ones), a hash of the whole name at its end, so that it
#: stays far below the 255 bytes most file systems allow with any suffix.
MAX_NAME_BYTES = 100
_HASH_CHARS = 12

#: Device names Windows reserves in any folder, with or without an
#: extension, whatever their case (superscript digits included).
_WINDOWS_RESERVED = frozenset(
    ["con", "prn", "aux", "nul"]
    + [f"{dev}{d}" for dev in ("com", "lpt") for d in "123456789\u00b9\u00b2\u00b3"])

_KEPT_PUNCTUATION = "-_."


def _kept(ch: str) -> bool:
    """Whether a character stays as it is: a Unicode letter, mark or digit, or - _ ."""
    return ch in _KEPT_PUNCTUATION or unicodedata.category(ch)[0] in "LMN"


def _clean(name: str) -> str:
    """NFC, every character that is not kept turned into ``_``, never empty."""
    text = unicodedata.normalize("NFC", str(name))
    return "".join(ch if _kept(ch) else "_" for ch in text) or "_"


def _shorten(clean: str, original: str, reserve: int = 0) -> str:
    """``clean`` if it fits :data:`MAX_NAME_BYTES` (less ``reserve``), else its
    start plus ``-`` and a hash of ``original``, so distinct long names stay distinct."""
    limit = MAX_NAME_BYTES - reserve
    if len(clean.encode("utf-8")) <= limit:
        return clean
    digest = hashlib.sha256(unicodedata.normalize("NFC", str(original)).encode("utf-8")).hexdigest()[:_HASH_CHARS]
    head = clean.encode("utf-8")[: limit - _HASH_CHARS - 1].decode("utf-8", errors="ignore")
    return f"{head}-{digest}"


def file_stem(name: str) -> str:
    """A safe file or folder name component for any trial, study or marker name.

    Letters, marks and digits of any script are kept, so are ``-``, ``_`` and
    ``.``; everything else becomes ``_``. Leading dots become ``_`` (no hidden
    files, never ``.`` or ``..``), so does a trailing dot (Windows drops it);
    a Windows device name (``CON``, ``nul.txt``, ``COM1``) gets a ``_`` in
    front. At most :data:`MAX_NAME_BYTES` UTF-8 bytes, longer names cut with
    a hash of the whole name. Compare stems with :func:`file_key`.
    """
    stem = _clean(name)
    dots = len(stem) - len(stem.lstrip("."))
    stem = "_" * dots + stem[dots:]
    if stem.endswith("."):
        stem = stem[:-1] + "_"
    stem = _shorten(stem, name, reserve=1)  # 1 byte kept for the device-name prefix
    if stem.split(".", 1)[0].casefold() in _WINDOWS_RESERVED:
        stem = "_" + stem
    return stem


def file_key(stem: str) -> str:
    """How file systems compare a name: macOS and Windows ignore case
    (casefold), and macOS normalisation (NFC after folding)."""
    return unicodedata.normalize("NFC", stem.casefold())


def model_name(name: str) -> str:
    """A name valid and unambiguous as a URDF link or joint, an MJCF element
    and an OpenSim component name.

    The characters of :func:`file_stem` (letters, marks and digits of any
    script, ``-``, ``_``, ``.``), everything else ``_``; a name of dots only
    (a parent or self reference in an OpenSim component path) becomes
    underscores. Cut to :data:`MAX_NAME_BYTES` UTF-8 bytes like file stems.
    Model names are case-sensitive in all three formats.
    """
    clean = _clean(name)
    if not clean.strip("."):
        clean = "_" * len(clean)
    return _shorten(clean, name)


# --------------------------------------------------------------------------- #
# Collisions
# --------------------------------------------------------------------------- #
def _show(name: str, most: int = 60) -> str:
    """A name quoted for a one-line message, shortened if long."""
    text = name if len(name) <= most else name[: most - 3] + "..."
    return repr(text)


def check_unique(names: Iterable[str], clean: Callable[[str], str], what: str, kind: str,
                 error: type[Exception] = ProblemError, where: str = "",
                 key: Callable[[str], str] = str) -> None:
    """Raise ``error`` (one line) if two of ``names`` become the same clean name.

    ``clean`` makes the clean name (``file_stem``, ``model_name``), ``key``
    says when two clean names are the same (``file_key`` for file names),
    ``what`` names the things (``"trials"``), ``kind`` the clean name
    (``"file name"``), ``where`` prefixes the message (a file).
    """
    seen: dict[str, tuple[str, str]] = {}
    for name in names:
        c = clean(name)
        k = key(c)
        if k in seen:
            first, first_clean = seen[k]
            if first == name:
                text = f"{what}: {_show(name)} appears twice"
            elif first_clean == c:
                text = f"{what} {_show(first)} and {_show(name)} both become the {kind} {_show(c)}; rename one"
            else:
                text = (f"{what} {_show(first)} and {_show(name)} become the {kind}s {_show(first_clean)} and "
                        f"{_show(c)}, the same name where case does not count (macOS, Windows); rename one")
            raise error(f"{where}: {text}" if where else text)
        seen[k] = (name, c)


def check_file_names(names: Iterable[str], what: str = "trials", error: type[Exception] = ProblemError,
                     where: str = "") -> None:
    """Refuse two ``names`` whose :func:`file_stem` is one file name (case ignored)."""
    check_unique(names, file_stem, what, "file name", error, where, key=file_key)


def check_model_names(names: Iterable[str], what: str = "markers", error: type[Exception] = MarkerError,
                      where: str = "") -> None:
    """Refuse two ``names`` whose :func:`model_name` is one model name."""
    check_unique(names, model_name, what, "model name", error, where)


def check_study_names(trials: Iterable[str], markers: Iterable[str], where: str = "") -> None:
    """A study's trial names must give distinct file names (ProblemError)
    and its marker names distinct model names (MarkerError)."""
    check_file_names(trials, "trials", ProblemError, where)
    check_model_names(markers, "markers", MarkerError, where)


# --------------------------------------------------------------------------- #
# Names that cannot be shown
# --------------------------------------------------------------------------- #
#: Bidirectional embeddings, overrides and isolates: they reorder the text
#: shown after them on a terminal or in an editor ("Trojan Source").
_BIDI = frozenset("\u202a\u202b\u202c\u202d\u202e\u2066\u2067\u2068\u2069")


def _fault(ch: str) -> str | None:
    """What is wrong with one character of a name, or None."""
    category = unicodedata.category(ch)
    if category == "Cc":
        return "a control character"
    if category in ("Zl", "Zp"):
        return "a line break"
    if ch in _BIDI:
        return "a bidirectional override"
    if category == "Cs":
        return "a lone surrogate"  # what Python makes of a file name's bytes that are not UTF-8
    return None


def unshowable(name: str, what: str) -> str | None:
    """Why ``name`` (a marker, trial, subject or study name, called ``what``)
    is refused, or None: a control character (ESC sequences would drive the
    terminal, a NUL ends a C string), a line break, a bidirectional override
    or a lone surrogate can be neither printed nor written to every file.
    The text names the thing and the character, the name shown escaped:
    ``marker 'T\\x1b[2J10' has a control character (U+001B)``."""
    for ch in str(name):
        fault = _fault(ch)
        if fault is not None:
            return f"{what} {_show(str(name))} has {fault} (U+{ord(ch):04X})"
    return None


# --------------------------------------------------------------------------- #
# Markdown and spreadsheets
# --------------------------------------------------------------------------- #
_MD_BACKSLASHED = set("\\`*[]|~")
_MD_ENTITIES = {"&": "&amp;", "<": "&lt;", ">": "&gt;"}


def _inert_underscore(text: str, i: int) -> bool:
    """An ``_`` between two letters or digits cannot start or end emphasis
    (CommonMark's flanking rules), so ``S1_bow`` needs no backslash."""
    return 0 < i < len(text) - 1 and text[i - 1].isalnum() and text[i + 1].isalnum()


def markdown_text(s: str) -> str:
    """``s`` as literal Markdown text, safe in a paragraph or a table cell.

    ``\\ ` * [ ] | ~`` and any ``_`` that could mark emphasis get a backslash;
    ``& < >`` become entities (no raw HTML, no ``<`` at all); a leading ``#``
    is escaped; control characters and line breaks become spaces (a line
    break would end a table row or a heading).
    """
    text = unicodedata.normalize("NFC", str(s))
    out = []
    for i, ch in enumerate(text):
        if ch in _MD_ENTITIES:
            out.append(_MD_ENTITIES[ch])
        elif ch in _MD_BACKSLASHED or (ch == "_" and not _inert_underscore(text, i)):
            out.append("\\" + ch)
        elif unicodedata.category(ch) in ("Cc", "Zl", "Zp"):
            out.append(" ")
        else:
            out.append(ch)
    escaped = "".join(out)
    return "\\" + escaped if escaped.startswith("#") else escaped


_PLAIN_CODE = re.compile(r"[\w.+-]+")


def markdown_code(s: str) -> str:
    """``s`` as a Markdown code span when it is plain (word characters and
    ``. + -``), else as escaped text: inside a code span nothing can be escaped."""
    return f"`{s}`" if _PLAIN_CODE.fullmatch(s) else markdown_text(s)


def text_cells(book: Any) -> int:
    """Keep every formula-looking text cell of an openpyxl workbook text;
    returns how many cells were changed.

    A string starting with ``=`` (which openpyxl takes for a formula) is
    stored as the text it is. Other strings are text in .xlsx anyway, but a
    cell that :func:`csv_text` would guard also gets Excel's quote prefix
    (the hidden ``'``), so that editing it does not turn it into a formula
    either; its value stays exactly the name.
    """
    changed = 0
    for sheet in book.worksheets:
        for row in sheet.iter_rows():
            for cell in row:
                if cell.data_type == "f":
                    cell.data_type = "s"
                if cell.data_type == "s" and isinstance(cell.value, str) and _FORMULA.match(cell.value):
                    cell.quotePrefix = True
                    changed += 1
    return changed


#: A text cell that a spreadsheet would run as a formula when it opens a CSV
#: (OWASP, "CSV Injection"): starting with = + - @ tab or carriage return,
#: after any apostrophes (so that csv_value can tell a guard from a name's own ').
_FORMULA = re.compile(r"'*[=+\-@\t\r]")


def csv_text(value: object) -> object:
    """A CSV cell that no spreadsheet runs as a formula: a string that starts
    like one (see :data:`_FORMULA`) gets a leading apostrophe, the usual text
    marker of spreadsheets; anything else (numbers such as -3.5 included) is
    returned as it is. :func:`csv_value` undoes it."""
    if isinstance(value, str) and _FORMULA.match(value):
        return "'" + value
    return value


def csv_value(cell: str) -> str:
    """A cell read back from a CSV that :func:`csv_text` wrote: the guarding
    apostrophe removed; every other cell as it is."""
    return cell[1:] if cell.startswith("'") and _FORMULA.match(cell, 1) else cell


def csv_frame(frame: "pd.DataFrame") -> "pd.DataFrame":
    """``frame`` with :func:`csv_text` applied to its column names and text
    cells, for ``to_csv``. Only columns holding such a cell are replaced
    (as object columns, every other value untouched), so a table without one
    is the very frame given and writes the same bytes as before."""
    guarded = {}
    for k in range(frame.shape[1]):
        values = frame.iloc[:, k]
        if values.dtype.kind == "O" and any(isinstance(v, str) and _FORMULA.match(v) for v in values):
            guarded[k] = [csv_text(v) for v in values]  # numbers, booleans, dates: never a formula
    columns = [csv_text(c) for c in frame.columns]
    if not guarded and columns == list(frame.columns):
        return frame
    out = frame.copy()
    for k, cells in guarded.items():
        out.isetitem(k, _object_series(cells, out.index))
    out.columns = columns
    return out


def _object_series(cells: list, index: Any) -> Any:
    """An object Series of ``cells``: no dtype inferred, so each value is written as before."""
    import pandas as pd
    return pd.Series(cells, index=index, dtype=object)


def plot_text(s: str) -> str:
    """``s`` as literal matplotlib text: a ``$`` would start mathtext, and a
    name such as ``a$\\frac{$`` would crash the plot, so each is escaped."""
    return str(s).replace("$", r"\$")
