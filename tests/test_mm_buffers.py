"""The speed machinery of drift.mm.gpmm changes no number: the threads over the covariance pairs,
the compiled kernels' scratch memory."""

import numpy as np
import pytest

from drift.mm import gpmm
from drift.mm.bench_problem import evaluate, load


def _random_gp(rng, n, D, E, with_iK):
    X = rng.standard_normal((n, D))
    beta = rng.standard_normal((n, E))
    log_l = rng.normal(0.0, 0.4, (D, E))
    log_sf2 = rng.normal(0.0, 0.4, E)
    m = rng.standard_normal(D)
    L = 0.3 * rng.standard_normal((D, D))
    s = L @ L.T + 0.01 * np.eye(D)
    iK = None
    if with_iK:
        G = 0.01 * rng.standard_normal((E, n, n))
        iK = G + np.swapaxes(G, 1, 2)
    return X, beta, log_l, log_sf2, m, s, iK


def _moments_and_grads(args, rng_cot):
    X, beta, log_l, log_sf2, m, s, iK = args
    M, S, V, vjp = gpmm.gp_moments(X, beta, log_l, log_sf2, m, s, iK)
    E, D = beta.shape[1], len(m)
    g = vjp(rng_cot.standard_normal(E), rng_cot.standard_normal((E, E)),
            rng_cot.standard_normal((D, E)))
    return [M, S, V, g.X, g.beta, g.log_l, g.log_sf2, g.m, g.s]


@pytest.mark.parametrize("with_iK", [True, False])
def test_gp_moments_bit_identical_with_one_or_two_threads(monkeypatch, with_iK):
    """Threads split the pairs, each computed whole by one thread: the results are the same to
    the last bit whatever the thread count, and on a second call."""
    args = _random_gp(np.random.default_rng(3), 200, 5, 4, with_iK)   # large enough to thread
    results = []
    for threads in ("1", "2", "2"):
        monkeypatch.setenv("DRIFT_THREADS", threads)
        results.append(_moments_and_grads(args, np.random.default_rng(7)))
    for other in results[1:]:
        for a, b in zip(results[0], other):
            assert np.array_equal(a, b)


def test_vjp_does_not_depend_on_later_calls(monkeypatch):
    """A roll-out calls the vjps after all the steps: a vjp taken from an earlier call of
    gp_moments must not depend on what later calls computed."""
    monkeypatch.setenv("DRIFT_THREADS", "2")
    rng = np.random.default_rng(5)
    first, second = _random_gp(rng, 200, 4, 3, True), _random_gp(rng, 200, 4, 3, True)
    reference = _moments_and_grads(first, np.random.default_rng(1))
    X, beta, log_l, log_sf2, m, s, iK = first
    M, S, V, vjp = gpmm.gp_moments(X, beta, log_l, log_sf2, m, s, iK)
    _moments_and_grads(second, np.random.default_rng(2))          # overwrites the scratch
    cot = np.random.default_rng(1)
    g = vjp(cot.standard_normal(3), cot.standard_normal((3, 3)), cot.standard_normal((4, 3)))
    for a, b in zip(reference, [M, S, V, g.X, g.beta, g.log_l, g.log_sf2, g.m, g.s]):
        assert np.array_equal(a, b)


def test_bench_problem_repeats_bit_identically(monkeypatch):
    """A roll-out repeated, and with one thread instead of two, gives the same bits."""
    problem = load("bench-car-small")["problem"]
    monkeypatch.setenv("DRIFT_THREADS", "2")
    J1, g1 = evaluate(problem)
    J2, g2 = evaluate(problem)
    monkeypatch.setenv("DRIFT_THREADS", "1")
    J3, g3 = evaluate(problem)
    assert J1 == J2 == J3 and np.array_equal(g1, g2) and np.array_equal(g1, g3)
