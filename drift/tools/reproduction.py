"""The reproduction report and the README's results block, generated from the claims ledger.

``python -m drift notebooks`` ends here (:func:`finish`): the notebooks' ledger files
(``figures/claims/<notebook>.csv``, :mod:`drift.claims`) are merged into ``figures/claims.csv``,
checked against ``notebooks/known_differences.csv`` (strict: an unlisted claim that does not
reproduce, or a listed one that does, fails the run), and two documents are written from them:

- ``figures/REPRODUCTION.md`` (:func:`report_markdown`): one row per paper item and claim — the
  paper's words, what was measured here against the claim's threshold, the verdict (with the
  listed reason for a known difference), the figure or table;
- the README's results table (:func:`results_block`): one row per paper item, rewritten between
  the markers ``<!-- results:begin -->`` and ``<!-- results:end -->``.

No number in either is written by hand, so neither can disagree with the ledger; a test
(``tests/test_reproduction_report.py``) checks that the committed README block and report are
what the committed ``figures/claims.csv`` generates.

**Snippets.** A notebook may write a short generated text (``figures/snippets/<name>.md``,
:func:`drift.plotting.save_snippet`) with the numbers a page of ``docs/`` quotes; every block
``<!-- snippet:<name>:begin -->`` ... ``<!-- snippet:<name>:end -->`` in ``docs/*.md`` and the
README is rewritten from it by :func:`finish` (:func:`update_snippets`), and a test checks that
the committed blocks are the committed snippets.
"""

from __future__ import annotations

import os
import re
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from drift.claims import (CLAIMS_DIRNAME, FULL, KINDS, LAB, MODEL, PAPER, REPRODUCED, assess,
                          merge_claims, read_known_differences)
from drift.paths import NOTEBOOKS_DIR, REPO_ROOT, atomic_write_text

KNOWN_FILE = NOTEBOOKS_DIR / "known_differences.csv"
README = REPO_ROOT / "README.md"
CLAIMS_FILE = "claims.csv"
REPORT_FILE = "REPRODUCTION.md"
BEGIN, END = "<!-- results:begin -->", "<!-- results:end -->"
SNIPPETS_DIRNAME = "snippets"
_SNIPPET = re.compile(r"<!-- snippet:([A-Za-z0-9_\-]+):begin -->\n(?:.*?\n)?<!-- snippet:\1:end -->",
                      re.S)


def snippet_block(name: str, text: str) -> str:
    """The block of snippet ``name`` holding ``text`` (markers included)."""
    return f"<!-- snippet:{name}:begin -->\n{text.strip()}\n<!-- snippet:{name}:end -->"


def snippet_documents() -> list[Path]:
    """The documents whose snippet blocks are generated: ``docs/*.md`` and the README."""
    return sorted((REPO_ROOT / "docs").glob("*.md")) + [README]


def with_snippets(text: str, snippets_dir: Path, where: str = "") -> str:
    """``text`` with every snippet block rewritten from ``snippets_dir/<name>.md``; a block
    whose snippet does not exist raises ``ValueError`` naming it."""
    def sub(m):
        path = Path(snippets_dir) / f"{m.group(1)}.md"
        if not path.is_file():
            raise ValueError(f"{where}: snippet {m.group(1)!r} has no generated file {path}")
        return snippet_block(m.group(1), path.read_text(encoding="utf-8"))
    return _SNIPPET.sub(sub, text)


def update_snippets(figures_dir: str | os.PathLike[str], documents=None) -> list[Path]:
    """Rewrite the snippet blocks of ``documents`` (default :func:`snippet_documents`) from
    ``figures_dir/snippets``; returns the documents changed."""
    changed = []
    for doc in documents if documents is not None else snippet_documents():
        if not Path(doc).is_file():
            continue
        text = Path(doc).read_text(encoding="utf-8")
        new = with_snippets(text, Path(figures_dir) / SNIPPETS_DIRNAME, str(doc))
        if new != text:
            atomic_write_text(doc, new)
            changed.append(Path(doc))
    return changed


def _cell(text) -> str:
    return str(text).replace("|", "\\|").strip()


def _full(claims: pd.DataFrame) -> pd.DataFrame:
    smoke = claims[claims["scale"] != FULL]
    if len(smoke):
        raise ValueError(f"the ledger holds rows at smoke size (not results): "
                         f"{sorted(set(smoke['notebook']))}; run those notebooks at full size")
    return claims


def _items(claims: pd.DataFrame) -> list[str]:
    """Paper items in the paper's order: ``Fig N ...`` by N, then the others (the project's own
    claims), each group in the order of its first claim in the ledger."""
    items = list(dict.fromkeys(claims["item"]))

    def key(item: str):
        m = re.match(r"Fig (\d+)", item)
        return (0, int(m.group(1))) if m else (1, 0)

    return sorted(items, key=key)             # stable: ties keep the ledger's order


def _measured(row) -> str:
    unit = f" {row.unit}" if row.unit else ""
    what = f"{row.what} = " if row.what else ""
    return f"{what}{row.measured}{unit} (claim: {row.op} {row.threshold}{unit})"


def _verdict(row, known: Mapping[str, str]) -> str:
    listed = row.claim in known
    if row.verdict == REPRODUCED:
        return "**reproduced, but listed as a known difference**" if listed else "reproduced"
    if listed:
        return f"known difference: {known[row.claim]}"
    return "**not reproduced** (not a known difference)"


def _link(figure: str, prefix: str) -> str:
    return f"[{Path(figure).stem}]({prefix}{figure})" if figure else ""


_KIND_TITLES = ((PAPER, "The paper's claims"), (MODEL, "Checks of this project's model"),
                (LAB, "The lab's promises"))
assert tuple(k for k, _ in _KIND_TITLES) == KINDS


def report_markdown(claims: pd.DataFrame, known: Mapping[str, str]) -> str:
    """``figures/REPRODUCTION.md`` for the merged ledger ``claims`` and ``known`` differences."""
    claims = _full(claims)
    a = assess(claims, known)
    lines = ["# Reproduction report", "",
             "Generated by `make figures` (`python -m drift notebooks`) from the claims ledger "
             f"[`{CLAIMS_FILE}`]({CLAIMS_FILE}) and "
             "[`notebooks/known_differences.csv`](../notebooks/known_differences.csv); do not "
             "edit it by hand. Every claim is recorded by the notebook named in the ledger "
             "(`drift.claims`), its verdict computed from the measured value and the threshold. "
             "Every Σrw (\"real-world\") number is a simulator result: no car is attached.", "",
             "A claim's kind says what it tests: **paper**, a statement of the paper (its words "
             "quoted verbatim, checked against the paper's text by a test); **model**, a check of "
             "this project's own model or formula against the paper passage it serves (quoted "
             "verbatim too); **lab**, a promise of the project's lab, in the words of the issue "
             "that made it. The headline is the paper's claims.", "",
             f"**{a.summary()}.**", ""]
    for kind, title in _KIND_TITLES:
        rows = claims[claims["kind"] == kind]
        if not len(rows):
            continue
        lines += [f"## {title}: {a.of_kind(kind).count()}", "",
                  "| paper item | claim | the words | here | verdict | figure |",
                  "| --- | --- | --- | --- | --- | --- |"]
        for item in _items(rows):
            for row in rows[rows["item"] == item].itertuples(index=False):
                here = _measured(row) + (f"; {row.note}" if row.note else "")
                lines.append(f"| {_cell(item)} | `{row.claim}` | \"{_cell(row.paper)}\" | "
                             f"{_cell(here)} | {_cell(_verdict(row, known))} | "
                             f"{_link(row.figure, '')} |")
        lines.append("")
    return "\n".join(lines).rstrip("\n") + "\n"


def results_block(claims: pd.DataFrame, known: Mapping[str, str]) -> str:
    """The README's results table (between :data:`BEGIN` and :data:`END`, markers included):
    one row per paper item with its notebook(s), figures and how many of its claims reproduce."""
    claims = _full(claims)
    a = assess(claims, known)
    lines = [BEGIN,
             "<!-- generated by `make figures` from figures/claims.csv; do not edit by hand -->",
             "", "| paper item | notebook | figures | claims |", "| --- | --- | --- | --- |"]
    for item in _items(claims):
        rows = claims[claims["item"] == item]
        notebooks = ", ".join(f"`{n}.py`" for n in dict.fromkeys(rows["notebook"]))
        figures = ", ".join(_link(f, "figures/") for f in dict.fromkeys(rows["figure"]) if f)
        status = "; ".join(
            f"{kind}: {int((sub['verdict'] == REPRODUCED).sum())} of {len(sub)} reproduced"
            for kind in KINDS for sub in [rows[rows["kind"] == kind]] if len(sub))
        differ = [c for c in rows["claim"] if c in a.known]
        other = [c for c in rows["claim"] if c in a.unexpected]
        if differ:
            status += "; known differences: " + ", ".join(f"`{c}`" for c in differ)
        if other:
            status += "; **not reproduced, unlisted**: " + ", ".join(f"`{c}`" for c in other)
        lines.append(f"| {_cell(item)} | {notebooks} | {figures} | {_cell(status)} |")
    lines += ["", f"{a.summary()}. Every claim, the paper's words and the measured values: "
                  f"[figures/{REPORT_FILE}](figures/{REPORT_FILE}).", END]
    return "\n".join(lines)


def replace_block(text: str, block: str) -> str:
    """``text`` with the part from :data:`BEGIN` to :data:`END` (markers included) replaced by
    ``block``. Raises ``ValueError`` unless each marker appears exactly once, in order."""
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"expected one {BEGIN} ... {END} block")
    head, rest = text.split(BEGIN)
    _, tail = rest.split(END)
    return head + block + tail


def read_block(text: str) -> str:
    """The block from :data:`BEGIN` to :data:`END`, markers included (as :func:`replace_block`)."""
    replace_block(text, "")                      # the same checks
    start = text.index(BEGIN)
    return text[start:text.index(END) + len(END)]


def finish(figures_dir: str | os.PathLike[str], *, smoke: bool = False,
           known_path: str | os.PathLike[str] = KNOWN_FILE,
           readme: str | os.PathLike[str] | None = README) -> int:
    """Merge, check and report the claims of ``figures_dir``; print the summary; return 0 when
    the ledger agrees with the known differences, else 1.

    Smoke runs (``smoke=True``) merge their rows and report how many there are; their verdicts
    are not results, so nothing is checked and no report is written. A full run fails on a row
    at smoke size, writes ``figures_dir/REPRODUCTION.md`` and the README block (when ``readme``
    is given and has the markers), then prints :meth:`drift.claims.Assessment.summary`."""
    figures_dir = Path(figures_dir)
    try:
        claims = merge_claims(figures_dir / CLAIMS_DIRNAME, figures_dir / CLAIMS_FILE)
        known = read_known_differences(known_path)
    except ValueError as exc:
        print(f"claims ledger: {exc}")
        return 1
    if smoke:
        print(f"{len(claims)} claims recorded at smoke size in {figures_dir / CLAIMS_FILE} "
              f"(verdicts of tiny runs: not results, not checked)")
        return 0
    smoke_rows = claims[claims["scale"] != FULL]
    if len(smoke_rows):
        print(f"claims ledger: {figures_dir / CLAIMS_DIRNAME} holds rows at smoke size of "
              f"{sorted(set(smoke_rows['notebook']))}: run them at full size (or remove their files)")
        return 1
    a = assess(claims, known)
    atomic_write_text(figures_dir / REPORT_FILE, report_markdown(claims, known))
    if readme is not None and Path(readme).is_file():
        text = Path(readme).read_text(encoding="utf-8")
        if BEGIN in text:
            new = replace_block(text, results_block(claims, known))
            if new != text:
                atomic_write_text(readme, new)
        try:
            update_snippets(figures_dir, [*sorted((Path(readme).parent / "docs").glob("*.md")),
                                          Path(readme)])
        except ValueError as exc:
            print(f"snippets: {exc}")
            return 1
    print(a.summary())
    return 0 if a.ok else 1
