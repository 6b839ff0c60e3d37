"""Parameter intervals calibrated through the data chain: a parametric bootstrap of the fit.

The interval of :func:`drift.lab.fit.fit` (cluster-robust Gauss-Newton, windows
as clusters) reflects the residual noise of *these* logs only. Logs that went
through a chain the model does not contain — closed-loop driving, motion
capture, velocities differentiated from the pose (Savitzky-Golay), encoder
steps, clock alignment (:mod:`drift.logs.adapter`) — give a best-fitting
parameter that is not the truth, and on the lab's acceptance data that bias
is larger than the noise interval (measured on the CI data, seed 0, low
noise: ``latency.delay`` fitted +5.4 % with a noise-only interval of ±0.9 %).
The remedy is to run the chain:

1. ``theta_hat``: the fit on the logs, ``M_hat`` its model.
2. For ``b = 1 .. B``: new training logs of ``M_hat`` through the same chain
   (:class:`Chain`: the same driver recipes, log lengths, sensor model and
   adapter), re-fitted by the same estimator (:func:`drift.lab.fit.refit`:
   the same start model, parameters, windows, residual scale and options)
   -> ``theta*_b``.
3. In the fit's coordinates ``z`` (``log theta`` for a parameter with a
   positive lower bound, else ``theta / c``): bias ``d = mean(z*) - z_hat``,
   spread ``s = sd(z*)``; the 95 % interval is
   ``z_hat - d +- t(0.975, B - 1) s sqrt(1 + 1/B)`` (the ``1/B``: the bias
   estimate's own error), mapped back to ``theta``; the bias-corrected value
   is ``z_hat - d``. Both are kept within the parameters' bounds.
4. The **calibrated model**: the fitted model with the bias-corrected values
   of every fitted parameter (the re-fitted base parameters too: their bias
   is what degrades the predictions).

**Two points** (``points=2``; an option, not the default). Step 3
assumes the bias is the same at the truth as at ``M_hat``. For
``latency.delay`` it is not: replicates at delays 0.0800 / 0.0835 / 0.0856 s
gave mean fits 0.0841 / 0.0858 / 0.0878 s (full size, seed 1), a bias that
shrinks as the delay grows, so one correction found about half of it and the
interval missed the truth ([0.0809, 0.0827] s against 0.08 s). The second
point measures the slope: ``B`` more replicates at the corrected values
``z1 = z_hat - d`` with the *same* streams as the first ``B`` (common random
numbers, so the noise cancels in the paired differences); per parameter the
slope of the estimator's mean is ``g = mean(z*_1 - z*_2) / (z_hat - z1)``,
and the centre solves ``mu(z) = z_hat`` on that line,
``z1 + (z_hat - mean(z*_2)) / g``, with the half width
``t(0.975, B - 1) sd(z*_2) sqrt(1 + 1/B) / g`` — the interval of the values
of the parameter whose replicates would centre on the fit (a linearised
test inversion). ``g`` is used only where its standard error is under
:data:`SLOPE_SE_MAX` of ``|z_hat - z1|`` and it is positive, within
:data:`SLOPE_RANGE`; elsewhere ``g = 1`` (the bias taken as constant, the
second point then refining the correction: one more step of the fixed-point
iteration ``z <- z + z_hat - mu(z)``; health says when the slope was not
increasing). It doubles the cost. Measured on the full acceptance suite (3
seeds, 8 effects, new drives, 8 replicates per point) it is **not better**:
the interval contains the truth in 23 of 24 cases, as with one point, but a
different one misses — the latency of seed 1 is now covered ([0.0791,
0.0810] s; its slope was not increasing, so this is the refined correction),
the latency of seed 2 over-corrected ([0.0656, 0.0798] s against 0.08 s,
fitted 0.0836 s), and the latency intervals of seeds 0 and 2 are about
eight times wider than seed 1's. The latency estimator's bias is not smooth enough in the delay for a
slope from 8 paired replicates (at the CI size the slope was "not
increasing" in 2 of 6 cases looked at). So the intervals stay one-point.

Two chains answer two questions (:attr:`Chain.same_drive`):

* **The same drive** (default): each replicate keeps its log's driver draws —
  the same manoeuvre schedule, driven in closed loop by ``M_hat`` — with new
  car and sensor streams. Its bias is the bias of *this* drive, so its
  corrected values make the calibrated model. Measured on the full-size
  acceptance cases (4 logs of 30 s, 10-step windows, low noise, 8
  replicates) where the uncalibrated fit's held-out error was worst:
  hidden ``friction_change`` seed 0, error / oracle 1.39 -> 1.03;
  ``load_transfer`` seed 2, 1.18 -> 1.03; and where the fit was already
  good it stays so (``friction_change`` seed 1, 1.00 -> 1.00). Its interval
  holds the sensor noise only (``friction_change`` seed 0: mu scale
  [0.6002, 0.6021] against the truth 0.6: too narrow).
* **New drives** (``same_drive=False``): new manoeuvre draws as well, so the
  spread covers what the experiment's design adds: the interval for the
  parameter over repeated experiments (on those cases the interval contains
  the truth in 23 of 24 against 15 of 24 for the fit's noise-only interval).
  Its bias is averaged over drives and corrects this drive less well
  (``friction_change`` seed 1: error / oracle 1.00 -> 1.22).

:func:`calibrate_fit` does both for a fit, :func:`calibrate_adopted` for the fit of the
effect a ranking adopted.

Assumption (that of any parametric bootstrap): the estimator's bias and spread
at ``M_hat`` are those at the truth — the bias is smooth in the parameters and
``M_hat`` is near the truth. It needs a simulator of the chain: for the lab's
generated data that is exact (:meth:`Chain.of_generated`); for real logs the
simulated car with its sensor model is an approximation of the real recorder,
and the interval is only as good as that approximation.

Cost: ``B`` data sets and ``B`` fits per point; at the acceptance suite's CI size (3 logs
of 20 s, 5-step windows) about 0.4 s + 1.0 s per replicate on one core, at the
full size about 3 s.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from scipy.stats import t as student_t

from drift.lab.fit import FitResult, Transform, refit
from drift.lab.generate import drive_logs
from drift.lab.rank import Ranking
from drift.logs.adapter import ConvertOptions, convert
from drift.simcar.sensors import SensorModel, get_sensor
from drift.vehicle.model import Model

#: default number of bootstrap replicates.
N_BOOT = 8
#: first seed index of the replicates' logs (training logs use 0.., held-out logs 1000..; see
#: :func:`drift.lab.generate.hidden_effect_dataset`), so replicates never reuse a log's streams.
REPLICATE_SEED_OFFSET = 1_000_000
#: two-point calibration: the slope of the bias is used only where its standard error is below
#: this fraction of the distance between the points (else the bias is taken as constant) ...
SLOPE_SE_MAX = 0.25
#: ... and within these bounds (an interval at most 4x wider or narrower than the one-point one).
SLOPE_RANGE = (0.25, 4.0)


@dataclass(frozen=True)
class Chain:
    """How a set of training logs was made, to make more of them from another model.

    ``mixes``: the driver recipe of each log (:mod:`drift.lab.excitation`);
    ``sensor``: the recorder (:class:`~drift.simcar.sensors.SensorModel` or
    a preset name); ``duration_s``, ``dt``: log length and control interval (s);
    ``seed``: the root seed; ``options``: the adapter's options;
    ``indices``: the logs' seed indices (:func:`drift.lab.generate.drive_logs`;
    default ``0 .. n - 1``); ``same_drive``: replicates keep each log's
    driver draws (the same manoeuvre schedule, driven by the replicate's
    model) and draw new car and sensor streams — the bias of *this* drive —
    instead of new drives too (``False``); ``arena``: half-sizes (m) of the
    arena the logs were driven in (None: unbounded).
    """

    mixes: tuple[str, ...]
    sensor: SensorModel | str = "low"
    duration_s: float = 20.0
    dt: float = 0.05
    seed: int = 0
    options: ConvertOptions = field(default_factory=ConvertOptions)
    indices: tuple[int, ...] | None = None
    same_drive: bool = True
    arena: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not self.mixes:
            raise ValueError("Chain.mixes is empty: no log to simulate")
        object.__setattr__(self, "mixes", tuple(self.mixes))
        object.__setattr__(self, "sensor", get_sensor(self.sensor))
        n = len(self.mixes)
        indices = tuple(range(n)) if self.indices is None else tuple(map(int, self.indices))
        if len(indices) != len(self.mixes):
            raise ValueError(f"Chain.indices has {len(indices)} entries for {n} logs")
        object.__setattr__(self, "indices", indices)

    @classmethod
    def of_generated(cls, data) -> Chain:
        """The chain of the training logs of a :class:`~drift.lab.generate.GeneratedData`."""
        t = data.truth
        train = [e for e in t["logs"] if e["split"] == "train"]
        return cls(mixes=tuple(e["mix"] for e in train), sensor=SensorModel(**t["noise"]),
                   duration_s=float(t["duration_s"]), dt=float(t["dt"]), seed=int(t["seed"]),
                   indices=tuple(int(e["seed_index"]) for e in train))

    @classmethod
    def of_simulated(cls, truth: Mapping, files: Sequence[str]) -> Chain:
        """The chain of the logs ``files`` (file names) written by ``python -m drift simulate``,
        from its ``truth.json`` record. The replicates drive the fitted model without the
        simulated world's process noise or per-episode perturbation (the lab does not know
        them)."""
        index = {e["file"]: i for i, e in enumerate(truth.get("logs", []))}
        missing = [f for f in files if f not in index]
        if missing:
            raise ValueError(f"the truth record does not list the logs {missing}: "
                             f"not written by this `drift simulate` run")
        arena = truth.get("arena")
        return cls(mixes=(truth["recipe"]["name"],) * len(files),
                   sensor=SensorModel(**truth["noise"]), duration_s=float(truth["duration_s"]),
                   dt=float(truth["dt"]), seed=int(truth["seed"]),
                   indices=tuple(index[f] for f in files),
                   arena=None if arena is None else tuple(map(float, arena)))

    def simulate(self, model: Model, replicate: int) -> list[pd.DataFrame]:
        """Training logs of ``model`` (tidy tables, through the adapter) for bootstrap replicate
        number ``replicate`` (its own car and sensor streams; the driver's as ``same_drive``)."""
        n = len(self.mixes)
        indices = [REPLICATE_SEED_OFFSET + replicate * n + i for i in range(n)]
        logs = drive_logs(model, list(self.mixes), seed=self.seed, noise=self.sensor,
                          duration_s=self.duration_s, dt=self.dt, seed_indices=indices,
                          driver_indices=list(self.indices) if self.same_drive else None,
                          arena=self.arena, label="simulated car (bootstrap replicate)")
        return [convert(raw, episode=i, options=self.options).data
                for i, (raw, _, _) in enumerate(logs)]


@dataclass(frozen=True)
class Calibration:
    """Outcome of :func:`chain_bootstrap` (module docstring).

    ``values``: the fit's values (``fit.values``); ``corrected``: bias-corrected values;
    ``lower``/``upper``: calibrated 95 % intervals; ``bias``: the estimated bias
    of the estimator at the fitted model (parameter units); ``spread``: the
    replicates' standard deviation in ``z``; ``replicates``: one row per
    replicate (the fitted values, ``health``); ``n_used``: replicates that
    entered (the failed fits are left out and counted in ``health``);
    ``model``: the calibrated model (the fit's model with the corrected
    values), or None when the model rejects them (said in ``health``);
    ``points``: 1 or 2 (module docstring), ``slope``: the slope ``g`` used per
    parameter (1 with one point); with two points ``spread`` and ``n_used``
    are those of the second point and ``replicates`` has both (column ``point``);
    ``center_z``: the interval's centre in ``z`` (:meth:`interval` widens it to another level).
    """

    fit: FitResult
    corrected: dict[str, float]
    lower: dict[str, float]
    upper: dict[str, float]
    bias: dict[str, float]
    spread: dict[str, float]
    replicates: pd.DataFrame
    n_used: int
    health: str
    model: Model | None = None
    slope: dict[str, float] | None = None
    points: int = 1
    center_z: dict[str, float] | None = None

    def interval(self, level: float) -> tuple[dict[str, float], dict[str, float]]:
        """``(lower, upper)`` at another coverage ``level``, from the same replicates (e.g. a
        simultaneous level for several intervals at once, ``1 - 0.05 / m``)."""
        if not 0.0 < level < 1.0:
            raise ValueError(f"level must lie in (0, 1), got {level!r}")
        names = tuple(self.fit.values)
        tf = Transform.build(self.fit.start_model, names, self.fit.options.get("bounds"))
        v = lambda d: np.array([d[n] for n in names])
        lower, upper = _bounds(tf, v(self.center_z), v(self.spread), v(self.slope), self.n_used,
                               level)
        return dict(zip(names, map(float, lower))), dict(zip(names, map(float, upper)))

    @property
    def values(self) -> Mapping[str, float]:
        """The fit's values."""
        return self.fit.values

    def table(self) -> pd.DataFrame:
        """One row per parameter: value, bias, corrected value, calibrated and noise-only 95 %."""
        return pd.DataFrame({"value": self.values, "bias": self.bias, "corrected": self.corrected,
                             "lower95": self.lower, "upper95": self.upper,
                             "noise_lower95": self.fit.lower, "noise_upper95": self.fit.upper,
                             "spread_z": self.spread, "slope": self.slope})


def chain_bootstrap(res: FitResult, simulate: Chain | Callable[[Model, int], Sequence],
                    n_boot: int = N_BOOT, seed: int = 0, level: float = 0.95,
                    points: int = 1) -> Calibration:
    """Calibrated intervals of the fit ``res`` by a parametric bootstrap through ``simulate``.

    ``simulate``: a :class:`Chain`, or a function ``(model, replicate) -> training logs``;
    ``n_boot`` (>= 3) replicates; ``seed`` seeds the re-fits' random starts; ``level`` the
    interval's coverage; ``points``: 1 (constant bias) or 2 (the bias's slope from a second
    set of ``n_boot`` replicates at the corrected values; module docstring). Raises
    ``ValueError`` when fewer than 3 replicates fit.
    """
    if isinstance(n_boot, bool) or not isinstance(n_boot, (int, np.integer)) or n_boot < 3:
        raise ValueError(f"n_boot must be an integer >= 3, got {n_boot!r}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"level must lie in (0, 1), got {level!r}")
    if res.health == "failed":
        raise ValueError(f"cannot calibrate a failed fit: {'; '.join(res.flags)}")
    if points not in (1, 2):
        raise ValueError(f"points must be 1 or 2, got {points!r}")
    make = simulate.simulate if isinstance(simulate, Chain) else simulate
    names = tuple(res.values)
    tf = Transform.build(res.start_model, names, res.options.get("bounds"))
    z_hat = tf.to_z(np.array([res.values[n] for n in names]))
    rows, zs = _replicates(res, make, res.model, n_boot, seed, names, tf, point=1)
    ok = ~np.isnan(zs).any(axis=1)
    B = int(ok.sum())
    if B < 3:
        raise ValueError(f"only {B} of {n_boot} bootstrap re-fits succeeded: "
                         f"no calibrated interval")
    d = zs[ok].mean(axis=0) - z_hat
    s = zs[ok].std(axis=0, ddof=1)
    lo, hi = tf.z_bounds
    z1 = np.clip(z_hat - d, lo, hi)
    center, spread, slope, n_used = z_hat - d, s, np.ones(len(names)), B
    failed = n_boot - B
    notes = [] if failed == 0 else [f"{failed} of {n_boot} re-fits failed (left out)"]
    clipped = [n for n, z, a, b in zip(names, z_hat - d, lo, hi) if not a <= z <= b]
    if clipped:
        notes.append("corrected value clipped to its bound: " + ", ".join(clipped))
    if points == 2:
        try:
            model1 = res.model.with_parameters(dict(zip(names, map(float, tf.to_theta(z1)))))
        except ValueError as exc:
            notes.append(f"second point skipped, corrected values rejected by the model: {exc}")
        else:
            rows2, zs2 = _replicates(res, make, model1, n_boot, seed, names, tf, point=2)
            rows += rows2
            two = _secant(z_hat, z1, zs, zs2, names)
            if two is None:
                notes.append("second point: fewer than 3 paired re-fits succeeded; "
                             "constant-bias correction kept")
            else:
                center, spread, slope, n_used, note = two
                notes += note
    corrected = tf.to_theta(np.clip(center, lo, hi))
    lower, upper = _bounds(tf, center, spread, slope, n_used, level)
    bias = tf.to_theta(z_hat + d) - tf.to_theta(z_hat)
    try:
        model = res.model.with_parameters({n: float(v) for n, v in zip(names, corrected)})
    except ValueError as exc:
        model = None
        notes.append(f"corrected values rejected by the model: {exc}")
    health = "; ".join(notes) or "ok"

    def named(v):
        return dict(zip(names, map(float, v)))
    return Calibration(fit=res, corrected=named(corrected),
                       lower=named(lower), upper=named(upper), bias=named(bias),
                       spread=named(spread), replicates=pd.DataFrame(rows), n_used=n_used,
                       health=health, model=model, slope=named(slope), points=points,
                       center_z=named(center))


def _replicates(res: FitResult, make, model: Model, n_boot: int, seed: int, names, tf,
                point: int) -> tuple[list[dict], np.ndarray]:
    """``n_boot`` re-fits of ``res`` on logs of ``model``: the rows (``point`` and ``replicate``
    numbered) and their ``z`` (n_boot, p), NaN for a failed re-fit. Replicate ``b`` has the same
    streams (logs and re-fit starts) at every point (common random numbers)."""
    rows, zs = [], np.full((int(n_boot), len(names)), np.nan)
    for b in range(int(n_boot)):
        logs = make(model, b)
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(b,)))
        rb = refit(res, logs, rng=rng)
        rows.append({"point": point, "replicate": b, **rb.values, "health": rb.health})
        if rb.health != "failed":
            zs[b] = tf.to_z(np.array([rb.values[n] for n in names]))
    return rows, zs


def _bounds(tf: Transform, center, spread, slope, n_used: int, level: float):
    """The interval ``center +- t(level) spread sqrt(1 + 1/n) / slope`` in ``z``, clipped to the
    bounds, in parameter units."""
    lo, hi = tf.z_bounds
    half = (student_t.ppf(0.5 + level / 2, n_used - 1) * spread * math.sqrt(1.0 + 1.0 / n_used)
            / slope)
    return (tf.to_theta(np.clip(center - half, lo, hi)),
            tf.to_theta(np.clip(center + half, lo, hi)))


def _secant(z_hat, z1, zs1, zs2, names):
    """The second point of the calibration (module docstring, "two points"): per parameter the
    slope ``g`` of the estimator's mean ``mu(z)`` between the fit ``z_hat`` and the corrected
    ``z1`` from the paired replicates, and the solution of ``mu(z) = z_hat`` on that line.
    Returns ``(center, spread, slope, n_used, notes)``, or None with fewer than 3 paired
    re-fits (the one-point calibration stands)."""
    ok2 = ~np.isnan(zs2).any(axis=1)
    both = ok2 & ~np.isnan(zs1).any(axis=1)
    notes = []
    if int(both.sum()) < 3:
        return None
    n2 = int(ok2.sum())
    mu2 = zs2[ok2].mean(axis=0)
    spread = zs2[ok2].std(axis=0, ddof=1)
    diff = zs1[both] - zs2[both]                 # paired: the noise common to both cancels
    dz = z_hat - z1
    se = diff.std(axis=0, ddof=1) / math.sqrt(int(both.sum()))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = diff.mean(axis=0) / dz
        known = (np.abs(dz) > 0) & (se < SLOPE_SE_MAX * np.abs(dz)) & (g > 0)
    slope = np.where(known, np.clip(g, *SLOPE_RANGE), 1.0)
    bad = [n for n, k, gi in zip(names, known, g) if not k and np.isfinite(gi) and gi <= 0]
    if bad:
        notes.append("estimator not increasing between the two points (slope 1 used): "
                     + ", ".join(bad))
    return z1 + (z_hat - mu2) / slope, spread, slope, n2, notes


def calibrate_fit(res: FitResult, chain: Chain | Callable[[Model, int], Sequence],
                  n_boot: int = N_BOOT, seed: int = 0, intervals: bool = True,
                  interval_points: int = 1) -> tuple[Calibration, Calibration | None]:
    """Both calibrations of ``res`` (module docstring): ``(same drives, new drives)``. The first
    makes the calibrated model (one point), the second the intervals (``interval_points``
    points; None with ``intervals=False``).
    ``chain`` may be a function ``(model, replicate) -> logs`` only without intervals: then it
    is used as it is for the first."""
    if isinstance(chain, Chain):
        same = chain_bootstrap(res, dataclasses.replace(chain, same_drive=True), n_boot, seed)
    elif intervals:
        raise TypeError("intervals need a Chain (its new-drive variant); got a function")
    else:
        same = chain_bootstrap(res, chain, n_boot, seed)
    new = (chain_bootstrap(res, dataclasses.replace(chain, same_drive=False), n_boot, seed,
                           points=interval_points) if intervals else None)
    return same, new


def calibrate_adopted(ranking: Ranking, chain: Chain | Callable[[Model, int], Sequence],
                      n_boot: int = N_BOOT, seed: int = 0, intervals: bool = True
                      ) -> tuple[Calibration, Calibration | None] | None:
    """:func:`calibrate_fit` of the fit of the effect ``ranking`` adopted (None when nothing
    was adopted or its fit failed)."""
    if ranking.adopted is None or ranking.fits[ranking.adopted].health == "failed":
        return None
    return calibrate_fit(ranking.fits[ranking.adopted], chain, n_boot, seed, intervals)
