"""The claims ledger: each claim of the paper a notebook checks, with the verdict the data give.

A notebook does not assert the paper's claims (a claim that does not reproduce here is a result,
not a crash). It records each one with one call, and the verdict is computed here from the
measured value, the comparison and the threshold — never passed in::

    from drift.claims import Ledger

    ledger = Ledger("fig04_oned", figures_dir, full=check_claims)
    ledger.claim("fig04.u0_sim_negative", "Fig 4 b",
                 "converges to the optimal policy ... the new data all in the negative u range",
                 summary["u0_sim"], "<", 0.0, kind="paper",
                 what="first action u0 of the Σc policy", figure="fig04_oned.png")

Arguments of :meth:`Ledger.claim`, in order:

- ``claim_id``: ``<item>.<name>``, lower case, digits and ``_`` (``fig07.prior_solves``,
  ``lab_confusion.ranks_first``); unique over all notebooks (the merge checks it) and stable,
  because ``notebooks/known_differences.csv`` lists claims by it;
- ``item``: the paper item (``"Fig 4 b"``, ``"Table I"``, ``"§V-B"``; for this project's own
  claims, e.g. the lab's, the issue that states them: ``"lab: hidden effect"``);
- ``paper``: the paper's words, verbatim (fragments joined by ``...``, each verbatim and in the
  paper's order; no gloss added: context goes in ``what`` or ``note``); a test checks every
  quote of kind ``paper`` or ``model`` against the paper's text (:func:`unquoted`); a ``lab``
  claim gives the words of the issue that made the promise;
- ``measured``, ``op``, ``threshold``: the verdict is ``measured <op> threshold``. ``op`` is one of
  :data:`OPS`: ``"<" "<=" ">" ">="`` (numbers), ``"==" "!="`` (numbers, booleans or strings),
  ``"between"`` (``threshold = (lo, hi)``, both ends included), ``"in"`` (``threshold`` a
  sequence of allowed values). A measured value that is not finite (NaN, inf, None) never
  reproduces a claim;
- ``kind`` (keyword, required): :data:`PAPER` (a statement of the paper), :data:`MODEL` (a
  check of this project's own model or formula: a closed-form value, a property of Σs or Σc)
  or :data:`LAB` (a promise of the lab); the report counts them apart, the paper's first. A
  claim that one policy or model beats another states the paired difference and its standard
  error (:func:`paired_difference`) and passes only beyond noise (a ratio of two models'
  prediction errors: the end of its paired block-bootstrap interval against 1,
  :func:`drift.lab.bootstrap.claim_bound`); its threshold comes from the paper's words, written
  beside the call, never set after seeing the number;
- keywords: ``what`` (what ``measured`` is, in a few words: "median total cost of the prior's
  runs"), ``unit`` (of ``measured`` and ``threshold``), ``figure`` (the figure or table it
  is seen in, a file name in ``figures_dir``: ``"fig07_turning.png"``), ``note`` (one line of
  context: "mean of 10 evaluated Σrw episodes"), ``fmt`` (format of the numbers, default
  ``".4g"``).

It returns the :class:`Claim` (with ``verdict``), so a notebook can print it.

**Where the rows go.** Every call rewrites ``<figures_dir>/claims/<notebook>.csv`` (atomically,
:func:`drift.paths.atomic_write_text`) with the rows this ledger has recorded so far: a re-run
of the notebook replaces its rows (a claim it no longer makes disappears), a cell re-run in
Jupyter replaces its own row, and a notebook that stops half-way leaves this run's rows only.
Notebooks run in parallel processes each write their own file; ``python -m drift notebooks``
merges them into ``figures/claims.csv`` (:func:`merge_claims`), checks them against
``notebooks/known_differences.csv`` (:func:`assess`) and writes the reproduction report.

**Smoke runs.** ``full`` says whether the notebook runs at the size its claims are stated for;
notebooks pass their ``check_claims`` parameter, which ``notebooks/smoke.json`` sets to
False. Rows of a run with ``full=False`` are written with ``scale = "smoke"``: their verdicts are
computed the same way but are not results — :func:`assess` reports them apart and never counts
them, and a full ``make figures`` fails if ``figures/claims/`` holds one. (Smoke runs write to
``out/smoke/figures/claims/``, never to ``figures/``.)

**Known differences.** ``notebooks/known_differences.csv`` has the columns ``claim, reason``:
the claims known not to reproduce here, each with a one-line reason. :func:`assess` is strict,
like a strict xfail: a claim that does not reproduce and is not listed fails the build, and so
does a listed claim that reproduces (the list must be updated) or a listed id no notebook
records.

For the car notebooks (``fig06_drift_sigma_c``, ``fig07_turning``, ``fig08_alg1_car``) and the
DART notebook (``lab_dart_logs``), the conversion is the same: create one ``Ledger`` with the
notebook's stem after the parameters cell, replace each ``assert`` of a paper claim under
``check_claims`` by a ``ledger.claim(...)`` call (the claim's id prefix is the figure: ``fig06.``,
``fig07.``, ``fig08.``, ``fig09.``, ``sample_efficiency.``, ``lab_dart.``), keep plain
``assert`` for what is a bug when it fails (a non-finite cost, a missing file), and add the ids
that do not reproduce to ``notebooks/known_differences.csv`` with their reason.

The module depends on the standard library, pandas and :mod:`drift.paths` only.
"""

from __future__ import annotations

import io
import math
import numbers
import os
import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from drift.paths import atomic_write_text

#: the comparisons a claim may use
OPS = ("<", "<=", ">", ">=", "==", "!=", "between", "in")
#: what a claim is a test of (:meth:`Ledger.claim`'s ``kind``): a statement of the paper, a check
#: of this project's own model or formula, a promise of the lab (its issues' words)
PAPER, MODEL, LAB = "paper", "model", "lab"
KINDS = (PAPER, MODEL, LAB)
#: the columns of a ledger file and of ``figures/claims.csv``, in order
COLUMNS = ("claim", "item", "kind", "paper", "what", "measured", "op", "threshold", "unit", "verdict",
           "notebook", "figure", "note", "scale")
REPRODUCED, NOT_REPRODUCED = "reproduced", "not reproduced"
FULL, SMOKE = "full", "smoke"
CLAIMS_DIRNAME = "claims"
KNOWN_COLUMNS = ("claim", "reason")
_ID = re.compile(r"^[a-z0-9_]+(\.[a-z0-9_]+)+$")
_NOTEBOOK = re.compile(r"^[A-Za-z0-9_]+$")


#: LaTeX macros of the paper's text and the characters the quotes write for them
_MACROS = {"Sigma": "Σ", "sigma": "σ", "pi": "π", "delta": "δ", "beta": "β", "psi": "ψ",
           "omega": "ω", "epsilon": "ε", "alpha": "α", "Lambda": "Λ", "mu": "μ", "dot": "",
           "mathbf": "", "mathcal": "", "text": "", "left": "", "right": ""}
_DASHES = str.maketrans({"–": "-", "—": "-", "−": "-", "’": "'", "‘": "'", "“": '"', "”": '"'})
#: what separates verbatim fragments in a quote
ELLIPSIS = re.compile(r"\s*(?:\.\.\.|…)\s*")


def normalize_text(text: str) -> str:
    """``text`` for comparing a quote with the paper: LaTeX macros as the characters above
    (``$\\Sigma_{rw}$`` -> ``Σrw``), markup (``$ { } _ ^ * \\``, Markdown emphasis) and all
    whitespace removed, dashes and quotation marks made plain, case folded. So ``Σc``,
    ``Σ_c`` and ``$\\Sigma_c$`` compare equal, and so do a quote and the paper across a line
    break; a word changed, added or left out does not."""
    text = re.sub(r"\\([A-Za-z]+)", lambda m: _MACROS.get(m.group(1), ""), str(text))
    text = text.translate(_DASHES)
    return re.sub(r"[\s$\\{}_^*]", "", text).casefold()


def quote_fragments(quote: str) -> list[str]:
    """The verbatim fragments of a quote: its text split at each ellipsis (``...`` or ``…``),
    empty pieces dropped."""
    return [f for f in ELLIPSIS.split(str(quote)) if f.strip()]


def unquoted(quote: str, source: str) -> list[str]:
    """The fragments of ``quote`` (:func:`quote_fragments`) that are not the words of
    ``source``: each fragment must occur in ``source`` (:func:`normalize_text` on both) after
    the end of the previous one, so an ellipsis only leaves words out, in the paper's order.
    Empty when the quote is verbatim."""
    body, start, missing = normalize_text(source), 0, []
    for fragment in quote_fragments(quote):
        at = body.find(normalize_text(fragment), start)
        if at < 0:
            missing.append(fragment)
        else:
            start = at + len(normalize_text(fragment))
    return missing


def paired_difference(a: Sequence[float], b: Sequence[float]) -> tuple[float, float]:
    """Mean and standard error of the paired differences ``a[i] - b[i]`` (``n >= 2`` pairs):
    ``(mean(d), std(d, ddof=1) / sqrt(n))``. A claim that one policy or model beats another
    states both and passes only beyond noise (e.g. ``mean - 2 SE > 0``)."""
    d = [float(x) - float(y) for x, y in zip(a, b, strict=True)]
    if len(d) < 2:
        raise ValueError(f"paired_difference needs at least 2 pairs, got {len(d)}")
    mean = sum(d) / len(d)
    var = sum((x - mean) ** 2 for x in d) / (len(d) - 1)
    return mean, math.sqrt(var / len(d))


def _plain(value):
    """numpy scalars to Python ones (``np.float64`` -> float, ``np.bool_`` -> bool)."""
    if hasattr(value, "item") and not isinstance(value, (str, bytes)) and getattr(value, "shape", None) == ():
        return value.item()
    return value


def _is_number(value) -> bool:
    return isinstance(value, numbers.Real) and not isinstance(value, bool)


def _finite(value) -> bool:
    if value is None:
        return False
    if _is_number(value):
        return math.isfinite(value)
    return True


def verdict(measured, op: str, threshold) -> bool:
    """Whether ``measured <op> threshold`` holds (see the module docstring for ``op``).

    A non-finite or missing ``measured`` gives False whatever ``op``. Raises ``ValueError`` for
    an unknown ``op`` or a malformed threshold, and ``TypeError`` when the types do not fit the
    comparison (a boolean or a string compared by order, a number against a string)."""
    measured, op = _plain(measured), str(op)
    if op not in OPS:
        raise ValueError(f"unknown comparison {op!r}; use one of {OPS}")
    if op in ("<", "<=", ">", ">="):
        threshold = _plain(threshold)
        for name, v in (("measured", measured), ("threshold", threshold)):
            if v is not None and not _is_number(v):
                raise TypeError(f"{op!r} compares numbers; {name} is {type(v).__name__} {v!r}")
        if not _finite(threshold):
            raise ValueError(f"the threshold of {op!r} must be a finite number, got {threshold!r}")
        if not _finite(measured):
            return False
        return {"<": measured < threshold, "<=": measured <= threshold,
                ">": measured > threshold, ">=": measured >= threshold}[op]
    if op == "between":
        if isinstance(threshold, (str, bytes)) or not isinstance(threshold, Sequence) or len(threshold) != 2:
            raise ValueError(f"'between' needs threshold = (lo, hi), got {threshold!r}")
        lo, hi = (_plain(t) for t in threshold)
        if not (_is_number(lo) and _is_number(hi) and math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"'between' needs finite numbers (lo, hi), got {threshold!r}")
        if lo > hi:
            raise ValueError(f"'between': lo {lo!r} > hi {hi!r}")
        if measured is not None and not _is_number(measured):
            raise TypeError(f"'between' compares numbers; measured is {type(measured).__name__}")
        return _finite(measured) and lo <= measured <= hi
    if op == "in":
        if isinstance(threshold, (str, bytes)) or not isinstance(threshold, (Sequence, set, frozenset)):
            raise ValueError(f"'in' needs a sequence of allowed values, got {threshold!r}")
        allowed = [_plain(t) for t in threshold]
        if not allowed:
            raise ValueError("'in' needs at least one allowed value")
        return _finite(measured) and any(_same(measured, a) for a in allowed)
    threshold = _plain(threshold)                 # "==" / "!="
    if not _finite(measured):
        return False
    return _same(measured, threshold) if op == "==" else not _same(measured, threshold)


def _same(a, b) -> bool:
    """Equality that does not mix kinds: a bool equals only a bool, a string only a string."""
    kinds = [bool if isinstance(v, bool) else str if isinstance(v, str) else
             numbers.Real if _is_number(v) else type(v) for v in (a, b)]
    if kinds[0] is not kinds[1]:
        raise TypeError(f"cannot compare {type(a).__name__} {a!r} with {type(b).__name__} {b!r}")
    return a == b


def _text(value, fmt: str) -> str:
    value = _plain(value)
    if value is None:
        return "none"
    if isinstance(value, bool) or isinstance(value, str):
        return str(value)
    if isinstance(value, numbers.Integral):
        return str(int(value))
    if _is_number(value):
        return format(float(value), fmt) if math.isfinite(value) else str(float(value))
    return str(value)


def _threshold_text(op: str, threshold, fmt: str) -> str:
    if op == "between":
        lo, hi = threshold
        return f"[{_text(lo, fmt)}, {_text(hi, fmt)}]"
    if op == "in":
        return "{" + ", ".join(_text(t, fmt) for t in threshold) + "}"
    return _text(threshold, fmt)


def _one_line(name: str, text: str) -> str:
    text = str(text)
    if "\n" in text or "\r" in text:
        raise ValueError(f"{name} must be one line, got {text!r}")
    return text.strip()


@dataclass(frozen=True)
class Claim:
    """One row of the ledger (the columns :data:`COLUMNS`); ``measured`` and ``threshold`` as
    written (formatted text), ``holds`` the verdict as a bool."""

    claim: str
    item: str
    kind: str
    paper: str
    what: str
    measured: str
    op: str
    threshold: str
    unit: str
    verdict: str
    notebook: str
    figure: str
    note: str
    scale: str

    @property
    def holds(self) -> bool:
        return self.verdict == REPRODUCED

    def row(self) -> dict:
        return {c: getattr(self, c) for c in COLUMNS}

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return (f"{self.claim} ({self.item}): {self.what or 'measured'} = {self.measured}{unit}, "
                f"claim {self.op} {self.threshold}{unit}: {self.verdict}"
                + (" [smoke size: not a result]" if self.scale == SMOKE else ""))


class Ledger:
    """The claims one notebook records: ``Ledger(notebook, figures_dir, full=True)``.

    ``notebook``: the notebook's stem (``"fig04_oned"``), which names its file
    ``<figures_dir>/claims/<notebook>.csv``; ``full``: whether the run is at the size its claims
    are stated for (else its rows are marked ``scale = "smoke"``). See the module docstring."""

    def __init__(self, notebook: str, figures_dir: str | os.PathLike[str], *, full: bool = True):
        if not _NOTEBOOK.match(str(notebook)):
            raise ValueError(f"notebook must be a notebook's stem (letters, digits, _), got {notebook!r}")
        self.notebook = str(notebook)
        self.path = Path(figures_dir) / CLAIMS_DIRNAME / f"{self.notebook}.csv"
        self.scale = FULL if full else SMOKE
        self._rows: dict[str, Claim] = {}

    @property
    def claims(self) -> tuple[Claim, ...]:
        return tuple(self._rows.values())

    def claim(self, claim_id: str, item: str, paper: str, measured, op: str, threshold, *,
              kind: str, what: str = "", unit: str = "", figure: str = "", note: str = "",
              fmt: str = ".4g") -> Claim:
        """Record one claim, its verdict computed by :func:`verdict`; rewrite the ledger file.
        Returns the :class:`Claim`."""
        if not _ID.match(str(claim_id)):
            raise ValueError(f"claim id {claim_id!r}: expected '<item>.<name>' in lower case, "
                             f"digits and '_' (e.g. 'fig04.u0_sim_negative')")
        if kind not in KINDS:
            raise ValueError(f"claim {claim_id}: kind {kind!r}; use one of {KINDS}")
        for name, value in (("item", item), ("paper", paper)):
            if not str(value).strip():
                raise ValueError(f"claim {claim_id}: {name} is empty")
        holds = verdict(measured, op, threshold)
        c = Claim(claim=str(claim_id), item=_one_line("item", item), kind=kind, paper=_one_line("paper", paper),
                  what=_one_line("what", what), measured=_text(measured, fmt), op=op,
                  threshold=_threshold_text(op, threshold, fmt), unit=_one_line("unit", unit),
                  verdict=REPRODUCED if holds else NOT_REPRODUCED, notebook=self.notebook,
                  figure=_one_line("figure", figure), note=_one_line("note", note),
                  scale=self.scale)
        self._rows[c.claim] = c                   # a re-run cell replaces its own row, in place
        self._write()
        return c

    def table(self) -> pd.DataFrame:
        return pd.DataFrame([c.row() for c in self._rows.values()], columns=list(COLUMNS))

    def _write(self) -> None:
        atomic_write_text(self.path, _csv(self.table()))


def _csv(df: pd.DataFrame) -> str:
    buf = io.StringIO()
    df.to_csv(buf, index=False, lineterminator="\n")
    return buf.getvalue()


def read_claims(path: str | os.PathLike[str]) -> pd.DataFrame:
    """A ledger file (one notebook's or the merged ``claims.csv``), every column as text.
    Raises ``ValueError`` naming the file when its columns are not :data:`COLUMNS`."""
    path = Path(path)
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    if tuple(df.columns) != COLUMNS:
        raise ValueError(f"{path}: columns {list(df.columns)}, expected {list(COLUMNS)}")
    bad = sorted(set(df["verdict"]) - {REPRODUCED, NOT_REPRODUCED})
    if bad:
        raise ValueError(f"{path}: unknown verdict(s) {bad}")
    bad = sorted(set(df["kind"]) - set(KINDS))
    if bad:
        raise ValueError(f"{path}: unknown kind(s) {bad}; use one of {KINDS}")
    return df


def merge_claims(claims_dir: str | os.PathLike[str], out: str | os.PathLike[str] | None = None
                 ) -> pd.DataFrame:
    """Concatenate every ``claims_dir/*.csv`` (one per notebook, by file name) into one table,
    and write it to ``out`` (atomically) when given. Raises ``ValueError`` when a claim id
    appears twice (in one notebook's file or in two) or a file is not named after the notebook
    its rows give."""
    claims_dir = Path(claims_dir)
    parts = []
    for path in sorted(claims_dir.glob("*.csv")) if claims_dir.is_dir() else []:
        df = read_claims(path)
        wrong = sorted(set(df["notebook"]) - {path.stem})
        if wrong:
            raise ValueError(f"{path}: rows of notebook(s) {wrong} in the file of {path.stem}")
        parts.append(df)
    merged = (pd.concat(parts, ignore_index=True) if parts
              else pd.DataFrame(columns=list(COLUMNS), dtype=str))
    twice = merged["claim"][merged["claim"].duplicated()]
    if len(twice):
        where = {c: sorted(merged.loc[merged["claim"] == c, "notebook"]) for c in twice}
        raise ValueError(f"claim id(s) recorded more than once: {where}")
    if out is not None:
        atomic_write_text(out, _csv(merged))
    return merged


def read_known_differences(path: str | os.PathLike[str]) -> dict[str, str]:
    """``notebooks/known_differences.csv`` as ``{claim id: reason}`` (a missing file: none).
    Raises ``ValueError`` naming the file for other columns, a repeated id or an empty reason."""
    path = Path(path)
    if not path.exists():
        return {}
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    if tuple(df.columns) != KNOWN_COLUMNS:
        raise ValueError(f"{path}: columns {list(df.columns)}, expected {list(KNOWN_COLUMNS)}")
    twice = sorted(set(df["claim"][df["claim"].duplicated()]))
    if twice:
        raise ValueError(f"{path}: claim(s) listed twice: {twice}")
    empty = sorted(df["claim"][df["reason"].str.strip() == ""])
    if empty:
        raise ValueError(f"{path}: claim(s) without a reason: {empty}")
    return dict(zip(df["claim"], df["reason"].str.strip()))


@dataclass(frozen=True)
class Assessment:
    """The ledger against the known differences (:func:`assess`); every field a tuple of claim
    ids in ledger order (``unrecorded``: in the list's order); ``kinds`` pairs each full-size
    claim with its kind (:data:`KINDS`)."""

    reproduced: tuple[str, ...]
    known: tuple[str, ...]         # not reproduced, listed: expected
    unexpected: tuple[str, ...]    # not reproduced, not listed: a regression
    holding: tuple[str, ...]       # listed, but reproduced: the list must be updated
    unrecorded: tuple[str, ...]    # listed, but no notebook records the claim
    smoke: tuple[str, ...]         # rows at smoke size: not results, not counted
    kinds: tuple[tuple[str, str], ...] = ()

    @property
    def ok(self) -> bool:
        return not (self.unexpected or self.holding or self.unrecorded)

    @property
    def n(self) -> int:
        return len(self.reproduced) + len(self.known) + len(self.unexpected) + len(self.holding)

    def of_kind(self, kind: str) -> "Assessment":
        """The same assessment restricted to the claims of ``kind`` (``unrecorded`` and
        ``smoke`` are kept whole: they have no kind in the ledger)."""
        ids = {c for c, k in self.kinds if k == kind}
        return Assessment(*(tuple(c for c in getattr(self, f) if c in ids)
                            for f in ("reproduced", "known", "unexpected", "holding")),
                          unrecorded=(), smoke=(),
                          kinds=tuple((c, k) for c, k in self.kinds if k == kind))

    def count(self) -> str:
        """``N claims: X reproduced, Y known differences (ids…)`` (no failure clauses)."""
        return (f"{self.n} claims: {len(self.reproduced)} reproduced, {len(self.known)} known "
                f"differences ({', '.join(self.known) or 'none'})")

    def summary(self) -> str:
        """The paper's claims first, then the model's checks and the lab's promises:
        ``paper: N claims: X reproduced, Y known differences (ids…); model: …; lab: …`` (a kind
        without claims left out, but for the paper's); then what fails the build."""
        parts = []
        for kind in KINDS:
            sub = self.of_kind(kind)
            if sub.n or kind == PAPER:
                parts.append(f"{kind}: {sub.count()}")
        line = "; ".join(parts)
        if self.unexpected:
            line += (f"; {len(self.unexpected)} NOT REPRODUCED and not in known_differences.csv "
                     f"({', '.join(self.unexpected)})")
        if self.holding:
            line += (f"; {len(self.holding)} listed in known_differences.csv but REPRODUCED "
                     f"({', '.join(self.holding)}): remove them from the list")
        if self.unrecorded:
            line += (f"; {len(self.unrecorded)} listed in known_differences.csv but recorded by "
                     f"no notebook ({', '.join(self.unrecorded)})")
        if self.smoke:
            line += f"; {len(self.smoke)} rows at smoke size (not results, not counted)"
        return line


def assess(claims: pd.DataFrame, known: Mapping[str, str]) -> Assessment:
    """Sort every full-size row of ``claims`` (:func:`read_claims` or :func:`merge_claims`) by
    its verdict and ``known`` (:func:`read_known_differences`); smoke rows are set apart."""
    full = claims[claims["scale"] == FULL]
    smoke = tuple(claims.loc[claims["scale"] != FULL, "claim"])
    holds = dict(zip(full["claim"], full["verdict"] == REPRODUCED))
    return Assessment(
        reproduced=tuple(c for c, h in holds.items() if h and c not in known),
        known=tuple(c for c, h in holds.items() if not h and c in known),
        unexpected=tuple(c for c, h in holds.items() if not h and c not in known),
        holding=tuple(c for c, h in holds.items() if h and c in known),
        unrecorded=tuple(c for c in known if c not in holds and c not in smoke),
        smoke=smoke, kinds=tuple(zip(full["claim"], full["kind"])))
