"""Tables of a markdown page generated from benchmark records (``dynamoma report --page``).

A generated table sits between two HTML comments, which markdown does not show::

    <!-- dynamoma report domm.jsonl --main kf,lin --setting frontal --table summary -->
    | HoldSR % [95 % Wilson] | frontal | vs `kf` (only it : only this row) | p |
    ...
    <!-- end report -->

Each comment is a line of its own, starting at the line's first column (an indented one,
e.g. in a code example, is left alone). The opening comment holds the arguments of the ``dynamoma report`` command that makes
the table (record files relative to the page's folder, ``--table`` naming which table);
regenerating the page replaces what lies between the comments with that command's table,
so the page cannot drift from its records, and ``--check`` says which tables did.
"""

from __future__ import annotations

import os
import re
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

__all__ = ["BEGIN", "END", "TABLES", "Block", "find_blocks", "fill_blocks", "update_page"]

#: The tables ``dynamoma report --table`` (and so a page) can hold, see
#: :func:`dynamoma.sim.report.table_markdown`.
TABLES = ("summary", "main", "ablation", "pairs", "objects", "versions")

BEGIN = "<!-- dynamoma report "
END = "<!-- end report -->"
_BEGIN = re.compile(r"^<!-- dynamoma report (?P<args>.*?)\s*-->\s*$")


@dataclass(frozen=True)
class Block:
    """One generated table: ``args`` (the ``dynamoma report`` arguments), the 1-based
    ``line`` of its opening comment, and the text it holds now (``body``), which spans
    character offsets ``start`` to ``end`` of the page."""

    args: tuple[str, ...]
    line: int
    start: int
    end: int
    body: str


def find_blocks(text: str, where: str = "page") -> list[Block]:
    """The generated tables of a page's ``text``; ``ValueError`` (naming ``where`` and the
    line) for an opening comment that does not parse, a block left open, a nested one or
    a closing comment without an opening one."""
    blocks: list[Block] = []
    open_at: tuple[int, tuple[str, ...], int] | None = None
    offset = 0
    for number, line in enumerate(text.splitlines(keepends=True), start=1):
        stripped = line.rstrip()  # a marker starts its line: an indented one (a code example) is text
        if stripped.startswith(BEGIN.strip()):
            m = _BEGIN.match(stripped)
            if m is None:
                raise ValueError(f"{where}:{number}: an opening comment must be one line ending in '-->'")
            if open_at is not None:
                raise ValueError(f"{where}:{number}: a generated table opens inside the one of line {open_at[0]}")
            try:
                args = tuple(shlex.split(m.group("args")))
            except ValueError as e:
                raise ValueError(f"{where}:{number}: cannot split the arguments: {e}") from None
            if not args:
                raise ValueError(f"{where}:{number}: the opening comment names no record files")
            open_at = (number, args, offset + len(line))
        elif stripped == END:
            if open_at is None:
                raise ValueError(f"{where}:{number}: '{END}' without an opening comment")
            first, args, start = open_at
            blocks.append(Block(args=args, line=first, start=start, end=offset, body=text[start:offset]))
            open_at = None
        offset += len(line)
    if open_at is not None:
        raise ValueError(f"{where}:{open_at[0]}: the generated table is not closed by '{END}'")
    return blocks


def fill_blocks(text: str, blocks: list[Block], bodies: list[str]) -> str:
    """``text`` with each block's body replaced by the matching entry of ``bodies`` (each
    ending in one newline)."""
    if len(blocks) != len(bodies):
        raise ValueError(f"{len(blocks)} blocks but {len(bodies)} bodies")
    out, last = [], 0
    for b, body in zip(blocks, bodies):
        out += [text[last:b.start], body.rstrip("\n") + "\n"]
        last = b.end
    out.append(text[last:])
    return "".join(out)


def update_page(path: str | os.PathLike, render: Callable[[tuple[str, ...], Path], str],
                check: bool = False) -> tuple[int, list[int]]:
    """Regenerate the tables of page ``path``: ``render(args, folder)`` gives the table
    (markdown) of a block's arguments, record files relative to ``folder`` (the page's).
    Returns (number of tables, opening lines of those that changed). With ``check`` the
    page is not written. Every table is rendered before anything is written (written
    beside and renamed), so a bad block leaves the page as it was; its error names the
    page and line."""
    page = Path(path)
    try:
        text = page.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise FileNotFoundError(f"--page: no such file: {page}") from None
    blocks = find_blocks(text, str(page))
    if not blocks:
        raise ValueError(f"{page}: no generated tables (a table opens with '{BEGIN}ARGS -->' and closes "
                         f"with '{END}')")
    bodies = []
    for b in blocks:
        try:
            bodies.append(render(b.args, page.parent).rstrip("\n") + "\n")
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"{page}:{b.line}: {e}") from None
    stale = [b.line for b, body in zip(blocks, bodies) if b.body != body]
    if stale and not check:
        tmp = page.with_name(page.name + ".tmp")
        tmp.write_text(fill_blocks(text, blocks, bodies), encoding="utf-8")
        os.replace(tmp, page)
    return len(blocks), stale
