"""The reproduction report and the README's results block: generated from the claims ledger, and
the committed ones are what the committed ledger generates; the runner's strict end."""

from __future__ import annotations

import argparse
import textwrap

import pytest

from drift.claims import Ledger, assess, merge_claims, read_claims, read_known_differences
from drift.paths import FIGURES_DIR, REPO_ROOT
from drift.tools import reproduction as rep

LEDGER = FIGURES_DIR / rep.CLAIMS_FILE


# --- the committed documents are what the committed ledger generates ----------------------------

def _committed():
    return read_claims(LEDGER), read_known_differences(rep.KNOWN_FILE)


def test_the_readme_results_block_is_what_the_ledger_generates():
    claims, known = _committed()
    assert rep.read_block(rep.README.read_text(encoding="utf-8")) == rep.results_block(claims, known), \
        "README.md's results block differs from figures/claims.csv: run make figures"


def test_the_reproduction_report_is_what_the_ledger_generates():
    claims, known = _committed()
    report = (FIGURES_DIR / rep.REPORT_FILE).read_text(encoding="utf-8")
    assert report == rep.report_markdown(claims, known), \
        "figures/REPRODUCTION.md differs from figures/claims.csv: run make figures"


def test_the_committed_ledger_is_the_merge_of_the_notebooks_files():
    assert merge_claims(FIGURES_DIR / "claims").equals(read_claims(LEDGER))


def test_the_committed_ledger_agrees_with_the_known_differences():
    a = assess(*_committed())
    assert a.ok and not a.smoke, a.summary()


def test_the_docs_link_the_generated_report_and_hold_no_results_table():
    text = (REPO_ROOT / "docs" / "reproduction.md").read_text(encoding="utf-8")
    assert "../figures/REPRODUCTION.md" in text
    assert "| paper item |" not in text, "docs/reproduction.md has a results table of its own"


# --- generation on a made-up ledger --------------------------------------------------------------

def _ledger(tmp_path, rows, full=True):
    ledger = Ledger("fig07_turning", tmp_path, full=full)
    for cid, item, holds in rows:
        ledger.claim(cid, item, "the prior | solves it", 3 if holds else 1, ">=", 2,
                     what="runs solved", figure="fig07_turning.png", note="of 20", kind="paper")
    return read_claims(ledger.path)


def test_the_report_has_a_row_per_claim_with_its_verdict(tmp_path):
    claims = _ledger(tmp_path, [("fig07.a", "Fig 7", True), ("fig07.b", "Fig 7", False),
                                ("fig07.c", "Fig 7 b", False)])
    text = rep.report_markdown(claims, {"fig07.b": "the prior solves 3 of 20 runs"})
    rows = [line for line in text.splitlines() if line.startswith("| Fig 7")]
    assert len(rows) == 3
    assert "`fig07.a`" in rows[0] and "| reproduced |" in rows[0]
    assert "known difference: the prior solves 3 of 20 runs" in rows[1]
    assert "**not reproduced** (not a known difference)" in rows[2]
    assert "runs solved = 1 (claim: >= 2); of 20" in rows[1]
    assert "the prior \\| solves it" in rows[0]                 # a pipe cannot break the table
    assert "[fig07_turning](fig07_turning.png)" in rows[0]
    assert "**paper: 3 claims: 1 reproduced, 1 known differences (fig07.b); 1 NOT REPRODUCED" in text


def test_the_results_block_has_a_row_per_paper_item(tmp_path):
    claims = _ledger(tmp_path, [("fig07.a", "Fig 7", True), ("fig07.b", "Fig 7", False),
                                ("fig07.c", "Fig 7 b", True)])
    block = rep.results_block(claims, {"fig07.b": "why"})
    assert block.startswith(rep.BEGIN) and block.endswith(rep.END)
    rows = [line for line in block.splitlines() if line.startswith("| Fig 7")]
    assert rows == [
        "| Fig 7 | `fig07_turning.py` | [fig07_turning](figures/fig07_turning.png) | paper: 1 of 2 "
        "reproduced; known differences: `fig07.b` |",
        "| Fig 7 b | `fig07_turning.py` | [fig07_turning](figures/fig07_turning.png) | paper: 1 of 1 reproduced |"]
    assert "paper: 3 claims: 2 reproduced, 1 known differences (fig07.b)." in block


def test_paper_items_come_in_the_papers_order(tmp_path):
    ledger = Ledger("nb", tmp_path)
    for cid, item in (("lab.a", "lab: x"), ("fig10.a", "Fig 10"), ("fig7.a", "Fig 7"),
                      ("seeds.a", "Fig 4 over 10 seeds"), ("fig2.a", "Fig 2, Table I"),
                      ("sigma.a", "Σrw calibration")):
        ledger.claim(cid, item, "words", 1.0, "<", 2.0, kind="paper")
    block = rep.results_block(read_claims(ledger.path), {})
    items = [line.split(" | ")[0][2:] for line in block.splitlines() if line.startswith("| ")][2:]
    assert items == ["Fig 2, Table I", "Fig 4 over 10 seeds", "Fig 7", "Fig 10", "lab: x",
                     "Σrw calibration"]


def test_smoke_rows_are_never_reported(tmp_path):
    claims = _ledger(tmp_path, [("fig07.a", "Fig 7", True)], full=False)
    with pytest.raises(ValueError, match="smoke"):
        rep.report_markdown(claims, {})
    with pytest.raises(ValueError, match="smoke"):
        rep.results_block(claims, {})


def test_replace_block_needs_one_pair_of_markers():
    text = f"a\n{rep.BEGIN}\nold\n{rep.END}\nb\n"
    assert rep.replace_block(text, "NEW") == "a\nNEW\nb\n"
    assert rep.read_block(text) == f"{rep.BEGIN}\nold\n{rep.END}"
    for bad in ("no markers", f"{rep.END}{rep.BEGIN}", f"{rep.BEGIN}{rep.BEGIN}{rep.END}"):
        with pytest.raises(ValueError, match="block"):
            rep.replace_block(bad, "x")


# --- finish: the runner's strict end ---------------------------------------------------------------

def _setup(tmp_path, rows, known: dict, full=True):
    figures = tmp_path / "figures"
    _ledger(figures, rows, full=full)
    known_path = tmp_path / "known_differences.csv"
    known_path.write_text("claim,reason\n" + "".join(f"{k},{v}\n" for k, v in known.items()))
    readme = tmp_path / "README.md"
    readme.write_text(f"# x\n\n{rep.BEGIN}\nold\n{rep.END}\n\nmore\n")
    return figures, known_path, readme


def _finish(figures, known_path, readme, **kw):
    return rep.finish(figures, known_path=known_path, readme=readme, **kw)


def test_finish_fails_on_a_claim_that_does_not_reproduce_and_is_not_listed(tmp_path, capsys):
    args = _setup(tmp_path, [("fig07.a", "Fig 7", True), ("fig07.b", "Fig 7", False)], {})
    assert _finish(*args) == 1
    assert "NOT REPRODUCED and not in known_differences.csv (fig07.b)" in capsys.readouterr().out


def test_finish_fails_on_a_listed_claim_that_holds(tmp_path, capsys):
    args = _setup(tmp_path, [("fig07.a", "Fig 7", True)], {"fig07.a": "was known not to"})
    assert _finish(*args) == 1
    assert "but REPRODUCED (fig07.a)" in capsys.readouterr().out


def test_finish_passes_with_listed_failures_and_writes_the_documents(tmp_path, capsys):
    figures, known_path, readme = _setup(tmp_path, [("fig07.a", "Fig 7", True),
                                                    ("fig07.b", "Fig 7", False)], {"fig07.b": "why"})
    assert _finish(figures, known_path, readme) == 0
    assert capsys.readouterr().out.strip() == "paper: 2 claims: 1 reproduced, 1 known differences (fig07.b)"
    claims = read_claims(figures / rep.CLAIMS_FILE)
    assert list(claims["claim"]) == ["fig07.a", "fig07.b"]
    assert (figures / rep.REPORT_FILE).read_text() == rep.report_markdown(claims, {"fig07.b": "why"})
    text = readme.read_text()
    assert text.startswith("# x\n\n") and text.endswith("\n\nmore\n")
    assert rep.read_block(text) == rep.results_block(claims, {"fig07.b": "why"})


def test_finish_refuses_smoke_rows_in_a_full_run(tmp_path, capsys):
    args = _setup(tmp_path, [("fig07.a", "Fig 7", True)], {}, full=False)
    assert _finish(*args) == 1
    assert "smoke size" in capsys.readouterr().out
    assert not (args[0] / rep.REPORT_FILE).exists()


def test_a_smoke_finish_checks_nothing_and_writes_no_report(tmp_path, capsys):
    figures, known_path, readme = _setup(tmp_path, [("fig07.a", "Fig 7", False)], {}, full=False)
    before = readme.read_text()
    assert _finish(figures, known_path, None, smoke=True) == 0
    assert "1 claims recorded at smoke size" in capsys.readouterr().out
    assert not (figures / rep.REPORT_FILE).exists() and readme.read_text() == before


# --- the runner: notebooks that record claims, end to end -------------------------------------------

CLAIMING = '''\
# %% [markdown]
# # Fig 0: a tiny notebook that records a claim

# %% tags=["parameters"]
figures_dir = "../figures"
value = 1.0

# %%
from drift.claims import Ledger
Ledger("{name}", figures_dir).claim("tiny.{name}", "Fig 0", "value is small", value, "<", 2.0, kind="paper")
'''

READER = '''\
# ---
# jupyter:
#   drift:
#     after:
#     - writer
# ---

# %% [markdown]
# # Fig 0: reads what writer wrote

# %% tags=["parameters"]
figures_dir = "../figures"

# %%
import pathlib
text = pathlib.Path(figures_dir, "writer.txt").read_text()
assert text == "written"
'''

WRITER = '''\
# %% [markdown]
# # Fig 0: writes slowly

# %% tags=["parameters"]
figures_dir = "../figures"

# %%
import pathlib, time
time.sleep(2)
pathlib.Path(figures_dir, "writer.txt").write_text("written")
'''


def _runner(tmp_path, monkeypatch, notebooks: dict, known: dict):
    import drift.tools.notebooks as nbmod

    nbdir = tmp_path / "notebooks"
    nbdir.mkdir(exist_ok=True)
    for name, text in notebooks.items():
        (nbdir / f"{name}.py").write_text(textwrap.dedent(text))
    known_path = nbdir / "known_differences.csv"
    known_path.write_text("claim,reason\n" + "".join(f"{k},{v}\n" for k, v in known.items()))
    monkeypatch.setattr(nbmod, "notebook_paths", lambda: sorted(nbdir.glob("*.py")))
    monkeypatch.setattr(nbmod, "FIGURES_DIR", tmp_path / "figures")
    monkeypatch.setattr(nbmod, "OUT_DIR", tmp_path / "out")
    monkeypatch.setattr(rep, "KNOWN_FILE", known_path)
    monkeypatch.setattr(rep, "README", tmp_path / "README.md")
    return nbmod.main(argparse.Namespace(smoke=False, only=None, jobs=2))


def test_make_figures_fails_on_an_unlisted_claim_and_passes_when_it_is_listed(tmp_path, monkeypatch,
                                                                             capsys):
    notebooks = {"one": CLAIMING.format(name="one"),
                 "two": CLAIMING.format(name="two").replace("value = 1.0", "value = 3.0")}
    assert _runner(tmp_path, monkeypatch, notebooks, {}) == 1
    out = capsys.readouterr().out
    assert "2 of 2 notebooks succeeded" in out
    assert "paper: 2 claims: 1 reproduced, 0 known differences (none); 1 NOT REPRODUCED" in out
    assert "wall time:" in out.splitlines()[-1]
    assert _runner(tmp_path, monkeypatch, notebooks, {"tiny.two": "too large on purpose"}) == 0
    assert "paper: 2 claims: 1 reproduced, 1 known differences (tiny.two)" in capsys.readouterr().out


def test_a_notebook_that_raises_still_fails_make_figures(tmp_path, monkeypatch, capsys):
    notebooks = {"one": CLAIMING.format(name="one"),
                 "bad": CLAIMING.format(name="bad") + "\n# %%\nraise ValueError('broken')\n"}
    assert _runner(tmp_path, monkeypatch, notebooks, {}) == 1
    assert "1 of 2 notebooks succeeded" in capsys.readouterr().out


def test_a_notebook_runs_after_the_one_its_header_names(tmp_path, monkeypatch):
    # sorted by name "reader" comes first and, run at once with jobs=2, would find no file
    assert _runner(tmp_path, monkeypatch, {"reader": READER, "writer": WRITER}, {}) == 0


def test_notebooks_that_wait_on_each_other_are_refused(tmp_path):
    from drift.tools.notebooks import NotebookStructureError, waves

    a = tmp_path / "a.py"
    a.write_text(textwrap.dedent(READER).replace("- writer", "- b"))
    b = tmp_path / "b.py"
    b.write_text(textwrap.dedent(READER).replace("- writer", "- a"))
    with pytest.raises(NotebookStructureError, match="wait on each other"):
        waves([a, b])
    assert [[p.stem for p in w] for w in waves([a])] == [["a"]]


# --- snippets: the numbers a docs page quotes are the generated ones ---------------------------

def test_every_snippet_block_of_the_docs_is_its_generated_snippet():
    snippets = FIGURES_DIR / rep.SNIPPETS_DIRNAME
    found = 0
    for doc in rep.snippet_documents():
        text = doc.read_text(encoding="utf-8")
        found += text.count(":begin -->") - text.count("<!-- results:begin -->")
        assert rep.with_snippets(text, snippets, doc.name) == text, \
            f"{doc.name}: a snippet block differs from figures/snippets/: run make figures"
    assert found >= 1, "no snippet block in the docs (docs/lab.md quotes the DART lab's numbers)"


def test_snippet_blocks_are_rewritten_and_a_missing_snippet_is_named(tmp_path):
    (tmp_path / "snippets").mkdir()
    (tmp_path / "snippets" / "x.md").write_text("measured 1.5\n")
    doc = tmp_path / "page.md"
    doc.write_text("before\n<!-- snippet:x:begin -->\nold 0.9\n<!-- snippet:x:end -->\nafter\n")
    assert rep.update_snippets(tmp_path, [doc]) == [doc]
    assert doc.read_text() == "before\n<!-- snippet:x:begin -->\nmeasured 1.5\n<!-- snippet:x:end -->\nafter\n"
    assert rep.update_snippets(tmp_path, [doc]) == []
    doc.write_text("<!-- snippet:y:begin -->\n\n<!-- snippet:y:end -->\n")
    with pytest.raises(ValueError, match="snippet 'y' has no generated file"):
        rep.update_snippets(tmp_path, [doc])


# --- no stale output: every file under figures/ is written by a notebook -------------------------

def test_every_file_under_figures_is_written_by_a_notebook():
    from drift.tools.notebooks import OUTPUTS_FILE, read_outputs
    outputs = read_outputs(FIGURES_DIR)
    assert outputs, "figures/outputs.csv is missing: run make figures"
    written = {f for files in outputs.values() for f in files}
    runner = {rep.CLAIMS_FILE, rep.REPORT_FILE, OUTPUTS_FILE}     # written by the runner itself
    present = {p.relative_to(FIGURES_DIR).as_posix() for p in FIGURES_DIR.rglob("*")
               if p.is_file() and not p.name.startswith(".")}
    assert not present - written - runner, \
        f"files under figures/ that no notebook writes (stale: remove them): {sorted(present - written - runner)}"
    assert not written - present, f"files of figures/outputs.csv that are missing: {sorted(written - present)}"


def test_the_runner_lists_what_each_notebook_wrote(tmp_path):
    from drift.tools.notebooks import NotebookRun, read_outputs, update_outputs
    (tmp_path / "a.png").write_text("x")
    (tmp_path / "claims").mkdir()
    (tmp_path / "claims" / "nb1.csv").write_text("x")
    runs = [NotebookRun("nb1", tmp_path / "nb1.ipynb", 1.0, None,
                        (str(tmp_path / "a.png"), str(tmp_path / "claims" / "nb1.csv"),
                         str(tmp_path.parent / "elsewhere.txt"))),
            NotebookRun("nb2", tmp_path / "nb2.ipynb", 1.0, "failed", (str(tmp_path / "a.png"),))]
    update_outputs(tmp_path, runs)
    assert read_outputs(tmp_path) == {"nb1": ("a.png", "claims/nb1.csv")}
    update_outputs(tmp_path, [NotebookRun("nb0", tmp_path / "nb0.ipynb", 1.0, None, ())])
    # a notebook that wrote nothing under figures/ has no row; the others' rows are kept
    assert read_outputs(tmp_path) == {"nb1": ("a.png", "claims/nb1.csv")}
    (tmp_path / "b.md").write_text("x")
    update_outputs(tmp_path, [NotebookRun("nb1", tmp_path / "nb1.ipynb", 1.0, None, (str(tmp_path / "b.md"),))])
    assert read_outputs(tmp_path) == {"nb1": ("b.md",)}           # a rerun replaces its rows


def test_a_write_is_recorded_where_drift_written_says(tmp_path, monkeypatch):
    from drift.paths import WRITTEN_ENV, atomic_write_text
    log = tmp_path / "log"
    monkeypatch.setenv(WRITTEN_ENV, str(log))
    atomic_write_text(tmp_path / "x.md", "x")
    atomic_write_text(tmp_path / "y.md", "y")
    assert log.read_text().split() == [str((tmp_path / "x.md").resolve()), str((tmp_path / "y.md").resolve())]


def test_every_reason_names_files_and_claims_that_exist():
    """A known difference's reason points at its evidence: every table or figure it names
    (``table_…``, ``fig…``) is a file under ``figures/`` that a notebook writes, every claim id
    it names is in the ledger, every doc it names exists; so no reason cites a stale output."""
    import re
    claims, known = _committed()
    ids = set(claims["claim"])
    stems = {p.stem for p in FIGURES_DIR.rglob("*") if p.is_file()}
    bad = {}
    for cid, reason in known.items():
        for name in re.findall(r"(?<![.\w])((?:table_|fig_|fig\d)[A-Za-z0-9_]*)\b(?!\.[a-z])", reason):
            if name not in stems:
                bad.setdefault(cid, []).append(name)
        for name in re.findall(r"\b([a-z0-9_]+\.[a-z0-9_]+)\b", reason):
            if name.split(".")[0] in {c.split(".")[0] for c in ids} and name not in ids:
                bad.setdefault(cid, []).append(name)
        for doc in re.findall(r"\b(docs/[A-Za-z0-9_.-]+\.md)\b", reason):
            if not (REPO_ROOT / doc).exists():
                bad.setdefault(cid, []).append(doc)
    assert not bad, f"reasons that name what does not exist: {bad}"
