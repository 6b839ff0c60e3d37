"""Paired block bootstrap of RMSE ratios: is one model's error below another's beyond noise?

Models ``a`` and ``b`` predict the same rows of measured data (one prediction table each, the
contract of :mod:`drift.lab.compare`); row ``i``'s error of model ``m`` is
``e_m[i] = y[i] - yhat_m[i]``. Per state, over the rows where every compared model predicts
(as ``compare(..., common_rows=True)``)::

    RMSE_m = sqrt(mean_i e_m[i]^2)                [unit of the state]
    ratio  = RMSE_a / RMSE_b                      [-]   (below 1: a is better)

**Why blocks.** Neighbouring 20 Hz errors are strongly correlated: the ``k``-step predictions of
rows ``i`` and ``i + 1`` start one step apart and share ``k - 1`` steps of logged commands, and on
the DART logs the errors' autocorrelation falls below about 0.2 only after ``2 k`` rows.
Resampling rows one by one would treat 400 correlated rows as 400 independent ones and give far
too narrow an interval. So the rows of each episode are cut into consecutive blocks of ``block``
rows (:func:`blocks`: the last block of an episode shorter, no block spanning two episodes), and
each replicate draws as many blocks as there are, with replacement (the non-overlapping block
bootstrap, Carlstein 1986). :func:`block_rows` is the block length used for a horizon.

**Why paired.** Every model's errors are resampled with the *same* blocks: a stretch of the log
that both models predict badly enters both RMSEs of a replicate together, so it moves the ratio
little instead of widening its interval. (Resampling each model on its own would ignore that the
two errors are measured on one log.)

Steps of :func:`paired_block_bootstrap` (inputs ``errors[name]: [N x S]``, ``episodes: [N]``):

1. per state, keep the rows where every model's error is finite;
2. cut the rows into blocks (:func:`blocks`);
3. per block: each model's sum of squared errors and the count of kept rows, per state;
4. draw ``n_boot x n_blocks`` block indices from ``rng`` (:func:`draw_blocks`: replicate ``j``
   draws block ``b`` ``w[j, b]`` times); replicate ``j``'s RMSE of a model is
   ``sqrt(sum_b w[j, b] sum_b / sum_b w[j, b] count_b)`` (:func:`resampled_rms`).

**One resampler for the whole lab.** Steps 4's two functions are the only place the lab draws
bootstrap blocks: :func:`paired_block_bootstrap` here, the per-bin intervals of
:func:`drift.lab.regions.error_by_region`, the per-region drops of
:func:`drift.lab.regions.drop_by_region` and the ranking's held-out drops
(:func:`drift.lab.rank.rank_effects`, step 3b) all cut their rows into blocks, sum each block,
and resample the sums with them. So for the same generator state and the same number of blocks
they draw the same blocks (``tests/test_lab_bootstrap.py`` checks each against this module).

The interval of a ratio (:meth:`PairedBootstrap.ratio`) is the percentile interval of the
replicates' ratios. A claim "a beats b" passes beyond noise when the upper end is below 1, "a is
worse than b" when the lower end is above 1; "a beats b in every state" when every state's does
(an intersection of tests, each at its own level, needs no multiplicity correction). The random
generator is passed in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from drift.lab.compare import STATES, LabDataError, check_measured, check_prediction

#: block length (rows) of the free run's errors: the longest finite horizon's (20 steps). A free
#: run's error is correlated over its whole episode, so its interval is too narrow (say so).
FREE_BLOCK = 40
#: the shortest block (rows, 1 s at 20 Hz)
MIN_BLOCK = 20


def block_rows(horizon) -> int:
    """Block length (rows) for the errors of ``horizon``-step predictions: ``max(2 k, 20)``, and
    :data:`FREE_BLOCK` for ``"free"``. Rows more than ``2 k`` apart share no prediction window
    (module docstring)."""
    if horizon == "free":
        return FREE_BLOCK
    if isinstance(horizon, (bool, np.bool_)) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise LabDataError(f"horizon {horizon!r} is neither an integer >= 1 nor 'free'")
    return max(2 * int(horizon), MIN_BLOCK)


def blocks(episodes, block: int) -> np.ndarray:
    """Contiguous blocks of rows: ``[n_blocks x 2]`` integer ``(start, stop)`` (stop exclusive).

    Each episode (a run of equal consecutive values of ``episodes``, ``[N]``) is cut into blocks
    of ``block`` rows from its first row; its last block is shorter when ``block`` does not divide
    its length. Every row is in exactly one block, in order, and no block spans two episodes.
    """
    ep = np.asarray(episodes)
    if ep.ndim != 1 or len(ep) == 0:
        raise LabDataError(f"episodes must be a non-empty 1-D array, got shape {ep.shape}")
    if isinstance(block, (bool, np.bool_)) or not isinstance(block, (int, np.integer)) or block < 1:
        raise LabDataError(f"block must be an integer >= 1 row, got {block!r}")
    bounds = np.r_[np.flatnonzero(ep[1:] != ep[:-1]) + 1, len(ep)]
    out, start = [], 0
    for stop in bounds:
        s = np.arange(start, stop, block)
        out.append(np.column_stack([s, np.minimum(s + block, stop)]))
        start = stop
    return np.vstack(out).astype(int)


@dataclass(frozen=True)
class PairedBootstrap:
    """Result of :func:`paired_block_bootstrap`.

    ``states``: the state names of the columns; ``rmse[name]``: ``[S]`` RMSE over the kept rows;
    ``replicates[name]``: ``[n_boot x S]`` RMSE of each replicate (NaN where a replicate drew no
    kept row of a state); ``n``: ``[S]`` kept rows; ``n_blocks``, ``block``: blocks and their
    length (rows).
    """

    states: tuple[str, ...]
    rmse: Mapping[str, np.ndarray]
    replicates: Mapping[str, np.ndarray]
    n: np.ndarray
    n_blocks: int
    block: int

    def ratio(self, a: str, b: str, level: float = 0.95) -> pd.DataFrame:
        """RMSE ratio ``a / b`` per state with its percentile interval at ``level``.

        Returns one row per state: ``state``, ``model``, ``reference`` (``a``, ``b``), ``ratio``
        (on the kept rows), ``lo``, ``hi`` (the interval), ``n`` (kept rows), ``blocks``,
        ``block`` (rows).
        """
        for name in (a, b):
            if name not in self.rmse:
                raise LabDataError(f"no model {name!r} in this bootstrap; it has {list(self.rmse)}")
        if not 0.0 < level < 1.0:
            raise LabDataError(f"level must be in (0, 1), got {level!r}")
        with np.errstate(invalid="ignore", divide="ignore"):
            point = self.rmse[a] / self.rmse[b]
            reps = self.replicates[a] / self.replicates[b]
        tail = (1.0 - level) / 2.0
        rows = []
        for j, s in enumerate(self.states):
            r = reps[:, j][np.isfinite(reps[:, j])]
            lo, hi = np.quantile(r, [tail, 1.0 - tail]) if len(r) else (np.nan, np.nan)
            rows.append({"state": s, "model": a, "reference": b, "ratio": float(point[j]),
                         "lo": float(lo), "hi": float(hi), "n": int(self.n[j]),
                         "blocks": self.n_blocks, "block": self.block})
        return pd.DataFrame(rows)

    def normalized_ratio(self, a: str, b: str, scale: Mapping[str, float],
                         level: float = 0.95) -> pd.DataFrame:
        """Ratio of the two models' normalized errors ``mean_s RMSE_m[s] / scale[s]`` (one
        number over the states, each divided by its ``scale``, e.g. the measured std), with its
        percentile interval at ``level``; one row as :meth:`ratio`, state ``"normalized"``."""
        for name in (a, b):
            if name not in self.rmse:
                raise LabDataError(f"no model {name!r} in this bootstrap; it has {list(self.rmse)}")
        if not 0.0 < level < 1.0:
            raise LabDataError(f"level must be in (0, 1), got {level!r}")
        w = np.array([float(scale[s]) for s in self.states])
        if not (np.all(np.isfinite(w)) and np.all(w > 0)):
            raise LabDataError(f"every scale must be positive, got {dict(zip(self.states, w))}")
        norm = {m: (np.mean(self.rmse[m] / w), np.mean(self.replicates[m] / w, axis=1)) for m in (a, b)}
        with np.errstate(invalid="ignore", divide="ignore"):
            reps = norm[a][1] / norm[b][1]
        reps = reps[np.isfinite(reps)]
        tail = (1.0 - level) / 2.0
        lo, hi = np.quantile(reps, [tail, 1.0 - tail]) if len(reps) else (np.nan, np.nan)
        return pd.DataFrame([{"state": "normalized", "model": a, "reference": b,
                              "ratio": float(norm[a][0] / norm[b][0]), "lo": float(lo), "hi": float(hi),
                              "n": int(self.n.min()), "blocks": self.n_blocks, "block": self.block}])

    def ratios(self, a: str, references: Sequence[str], level: float = 0.95) -> pd.DataFrame:
        """:meth:`ratio` of ``a`` against each of ``references``, stacked."""
        return pd.concat([self.ratio(a, b, level) for b in references], ignore_index=True)


def draw_blocks(n_blocks: int, *, rng: np.random.Generator, n_boot: int) -> np.ndarray:
    """How often each replicate draws each block: ``[n_boot x n_blocks]`` float counts.

    Replicate ``j`` draws ``n_blocks`` block indices uniformly with replacement,
    ``rng.integers(0, n_blocks, size=(n_boot, n_blocks))[j]``; ``w[j, b]`` counts how many of
    them are ``b`` (each row sums to ``n_blocks``). The lab's one block draw (module docstring,
    step 4): every bootstrap of the lab calls it, so the same generator state and block count
    give the same blocks everywhere.
    """
    if not isinstance(rng, np.random.Generator):
        raise LabDataError("rng must be a numpy.random.Generator")
    if isinstance(n_blocks, (bool, np.bool_)) or not isinstance(n_blocks, (int, np.integer)) \
            or n_blocks < 1:
        raise LabDataError(f"n_blocks must be an integer >= 1, got {n_blocks!r}")
    n_blocks, n_boot = int(n_blocks), int(n_boot)
    pick = rng.integers(0, n_blocks, size=(n_boot, n_blocks))
    flat = (pick + n_blocks * np.arange(n_boot)[:, None]).ravel()
    return np.bincount(flat, minlength=n_boot * n_blocks).reshape(n_boot, n_blocks).astype(float)


def resampled_rms(weights: np.ndarray, sums: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Root mean square of each replicate from per-block sums: ``sqrt((w @ sums) / (w @ counts))``.

    ``weights``: ``[n_boot x B]`` (:func:`draw_blocks`); ``sums``: ``[B x K]`` (or ``[B]``) each
    block's sum of squared errors per column; ``counts``: ``[B x K]``, ``[B]`` (one count for
    every column) the rows each sum holds. Returns ``[n_boot x K]`` (``[n_boot]``); NaN where a
    replicate drew no row of a column.
    """
    w = np.asarray(weights, dtype=float)
    sums, counts = np.asarray(sums, dtype=float), np.asarray(counts, dtype=float)
    if w.ndim != 2 or sums.shape[0] != w.shape[1] or counts.shape[0] != w.shape[1]:
        raise LabDataError(f"weights {w.shape}, sums {sums.shape} and counts {counts.shape} do not "
                           "share their blocks")
    denom = w @ counts
    if counts.ndim == 1 and sums.ndim == 2:
        denom = denom[:, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.sqrt((w @ sums) / denom)


def paired_block_bootstrap(errors: Mapping[str, np.ndarray], episodes, *, rng: np.random.Generator,
                           n_boot: int = 2000, block: int = MIN_BLOCK,
                           states: Sequence[str] | None = None) -> PairedBootstrap:
    """RMSE of every model, with its replicates resampled in the same contiguous blocks.

    Parameters
    ----------
    errors : ``{model name: [N x S] errors}`` (or ``[N]`` for one state), the same rows for
        every model (measured minus predicted, state units; NaN where no prediction exists).
    episodes : ``[N]`` episode of each row (rows of an episode consecutive).
    rng : generator of the resampling (explicit; no global seed).
    n_boot : replicates; block : rows per block (:func:`block_rows`).
    states : names of the ``S`` columns (default ``s0, s1, ...``).

    Returns a :class:`PairedBootstrap`. Steps: module docstring.
    """
    if not isinstance(rng, np.random.Generator):
        raise LabDataError("rng must be a numpy.random.Generator")
    if isinstance(n_boot, (bool, np.bool_)) or not isinstance(n_boot, (int, np.integer)) or n_boot < 2:
        raise LabDataError(f"n_boot must be an integer >= 2, got {n_boot!r}")
    if not errors:
        raise LabDataError("no model's errors given")
    arrays = {}
    for name, e in errors.items():
        e = np.asarray(e, dtype=float)
        arrays[str(name)] = e[:, None] if e.ndim == 1 else e
    shapes = {e.shape for e in arrays.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 2:
        raise LabDataError(f"every model's errors must be the same [N x S] rows, got shapes {shapes}")
    n_rows, n_states = next(iter(shapes))
    states = tuple(states) if states is not None else tuple(f"s{j}" for j in range(n_states))
    if len(states) != n_states:
        raise LabDataError(f"{len(states)} state names for {n_states} columns")
    ep = np.asarray(episodes)
    if ep.shape != (n_rows,):
        raise LabDataError(f"episodes must have the errors' {n_rows} rows, got shape {ep.shape}")
    # 1. the rows every model predicts, per state
    kept = np.logical_and.reduce([np.isfinite(e) for e in arrays.values()])
    if not kept.any(axis=0).all():
        empty = [s for s, k in zip(states, kept.any(axis=0)) if not k]
        raise LabDataError(f"no row where every model predicts state(s) {empty}")
    # 2.-3. blocks and their sums
    spans = blocks(ep, block)
    starts = spans[:, 0]
    counts = np.add.reduceat(kept.astype(float), starts, axis=0)                  # [B x S]
    sums = {name: np.add.reduceat(np.where(kept, e, 0.0) ** 2, starts, axis=0)   # [B x S]
            for name, e in arrays.items()}
    # 4. the same drawn blocks for every model
    w = draw_blocks(len(spans), rng=rng, n_boot=int(n_boot))                     # [n_boot x B]
    reps = {name: resampled_rms(w, s, counts) for name, s in sums.items()}       # [n_boot x S]
    n = kept.sum(axis=0)
    rmse = {name: np.sqrt(s.sum(axis=0) / n) for name, s in sums.items()}
    return PairedBootstrap(states=states, rmse=rmse, replicates=reps, n=n, n_blocks=len(spans),
                           block=int(block))


def bootstrap_predictions(measured: pd.DataFrame, predictions: Mapping[str, pd.DataFrame], *,
                          rng: np.random.Generator, states: Sequence[str] = STATES,
                          n_boot: int = 2000, block: int = MIN_BLOCK) -> PairedBootstrap:
    """:func:`paired_block_bootstrap` of the errors of one prediction table per model.

    ``measured``: tidy data (its ``episode`` column gives the blocks' episodes);
    ``predictions``: ``{model name: DataFrame}`` for one horizon, e.g.
    ``{"nominal": predict(nominal, data, (10,))[10], "persistence": persistence(data, (10,))[10]}``.
    """
    check_measured(measured, states)
    errors = {}
    for name, p in predictions.items():
        check_prediction(measured, p, f"prediction {name!r}", states)
        errors[name] = (measured[list(states)].to_numpy(dtype=float)
                        - p[list(states)].to_numpy(dtype=float))
    return paired_block_bootstrap(errors, measured["episode"].to_numpy(), rng=rng, n_boot=n_boot,
                                  block=block, states=states)


def worst_bound(table: pd.DataFrame, op: str) -> pd.Series:
    """The row of a ratio table (:meth:`PairedBootstrap.ratio`, stacked) that decides a claim
    over all its rows: for ``op = "<"`` ("better in every row") the row with the largest upper
    end ``hi``, for ``">"`` ("worse in every row") the one with the smallest lower end ``lo``; a
    row whose end is not finite first (the claim then cannot pass)."""
    if op not in ("<", ">"):
        raise LabDataError(f"op must be '<' or '>', got {op!r}")
    if table.empty:
        raise LabDataError("no ratio to decide on")
    col = "hi" if op == "<" else "lo"
    values = table[col].to_numpy(dtype=float)
    if not np.isfinite(values).all():         # an interval that could not be computed decides
        return table.iloc[int(np.flatnonzero(~np.isfinite(values))[0])]
    return table.iloc[int(np.argmax(values) if op == "<" else np.argmin(values))]


def interval_text(row, fmt: str = ".3f") -> str:
    """``"vy (10 steps) vs persistence: 0.812 [0.734, 0.901]"`` for a row of a ratio table (its
    ``state``, ``reference``, ``ratio``, ``lo``, ``hi``; ``file`` and ``horizon`` when present)."""
    where = []
    if "file" in row and pd.notna(row["file"]):
        where.append(str(row["file"]))
    if "horizon" in row and pd.notna(row["horizon"]):
        where.append("free run" if row["horizon"] == "free" else
                     f"{row['horizon']} step{'s' if row['horizon'] != 1 else ''}")
    return (f"{row['state']}{' (' + ', '.join(where) + ')' if where else ''} vs {row['reference']}: "
            f"{row['ratio']:{fmt}} [{row['lo']:{fmt}}, {row['hi']:{fmt}}]")


def claim_bound(table: pd.DataFrame, op: str) -> tuple[float, str]:
    """What a claim over the rows of a ratio table records: ``(bound, note)``.

    ``bound`` is the decisive end (:func:`worst_bound`: the largest upper end for ``op = "<"``,
    the smallest lower end for ``">"``), to compare with 1; ``note`` names that comparison with
    its interval, the most extreme point ratio when another row has it, and how many of the
    intervals lie on the claimed side of 1, e.g. ``"decisive: vx (10 steps) vs nominal: 0.988
    [0.912, 1.071] (95 % interval); 5 of 8 intervals below 1"``.
    """
    decisive = worst_bound(table, op)
    extreme = table.loc[table.ratio.idxmax() if op == "<" else table.ratio.idxmin()]
    held = int((table.hi < 1).sum() if op == "<" else (table.lo > 1).sum())
    note = f"decisive: {interval_text(decisive)} (95 % interval); "
    if extreme.name != decisive.name:
        note += f"{'largest' if op == '<' else 'smallest'} ratio: {interval_text(extreme)}; "
    note += f"{held} of {len(table)} intervals {'below' if op == '<' else 'above'} 1"
    return float(decisive["hi" if op == "<" else "lo"]), note
