"""The markdown the comparison tools generate: table rows and the GENERATED block of a docs page.

tools/compare_couplings.py (docs/couplings.md) and tools/compare_delay.py (docs/remote.md) print
their tables with these and write them between their page's GENERATED markers; the prose around
the markers is written by hand and kept as it is.
"""

from __future__ import annotations

from pathlib import Path


def row(*cells: object) -> str:
    """One table row, `| a | b |` (a cell may itself hold `x | y`: two columns)."""
    return "| " + " | ".join(str(cell) for cell in cells) + " |"


def header(*names: str) -> list[str]:
    """A table's header row and the rule under it (one `---` per name)."""
    return [row(*names), "|" + "---|" * len(names)]


def write_generated(doc: Path, text: str, begin: str, end: str, title: str) -> None:
    """Put `text` between the `begin` and `end` markers of `doc`, keeping what is around them;
    a page without the markers gets them at its end, a missing page is made with `title`."""
    page = doc.read_text() if doc.exists() else f"{title}\n"
    if begin not in page or end not in page:
        page += f"\n{begin}\n{end}\n"
    head, rest = page.split(begin, 1)
    _, tail = rest.split(end, 1)
    doc.write_text(f"{head}{begin}\n{text}\n{end}{tail}")
