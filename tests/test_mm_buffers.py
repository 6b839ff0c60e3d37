"""The speed machinery of drift.mm.gpmm changes no number: the pool of reused pair arrays, the
threads over the covariance pairs."""

import numpy as np
import pytest

from drift.mm import gpmm
from drift.mm.bench_problem import evaluate, load


def test_pool_gives_back_and_reuses_an_array():
    pool = gpmm._BufferPool(min_bytes=1 << 10)
    a = pool.take((64, 64))
    assert a.shape == (64, 64) and pool._bytes == 0
    pool.give(a)
    assert pool._bytes == a.nbytes
    again = pool.take((64, 64))
    assert again is a                                 # the same memory, reused
    assert pool._bytes == 0
    assert pool.take((64, 64)) is not a               # nothing kept: a new array


def test_pool_limits_small_arrays_bytes_and_shapes():
    pool = gpmm._BufferPool(min_bytes=1 << 10, max_bytes=3 * 64 * 64 * 8, max_shapes=2)
    pool.give(np.empty((4, 4)))                       # under min_bytes: never kept
    assert not pool._free
    for a in [pool.take((64, 64)) for _ in range(4)]:
        pool.give(a)
    assert pool._bytes == 3 * 64 * 64 * 8             # the fourth did not fit
    for shape in [(32, 128), (16, 256)]:              # two more shapes: the oldest is dropped
        pool.give(pool.take(shape))
    assert (64, 64) not in pool._free and len(pool._free) <= 2
    pool.clear()
    assert pool._bytes == 0 and not pool._free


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
def test_gp_moments_bit_identical_with_one_or_two_threads_and_pooled_arrays(monkeypatch, with_iK):
    """Threads split only element-wise work and pooled arrays are written before they are read:
    the results are the same to the last bit whatever the thread count, and with a reused array
    (second call) as with a fresh one (after emptying the pool)."""
    args = _random_gp(np.random.default_rng(3), 200, 5, 4, with_iK)   # large enough to thread
    results = []
    for threads in ("1", "2", "2"):
        monkeypatch.setenv("DRIFT_THREADS", threads)
        if threads == "1":
            gpmm.release_buffers()
        results.append(_moments_and_grads(args, np.random.default_rng(7)))
    for other in results[1:]:
        for a, b in zip(results[0], other):
            assert np.array_equal(a, b)


def test_vjp_does_not_read_the_scratch_array_of_later_calls(monkeypatch):
    """Every call of gp_moments reuses the same scratch memory for its pairs; a vjp taken from an
    earlier call must not depend on it (a roll-out calls the vjps after all the steps)."""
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
    """Every step of a roll-out reuses the pooled scratch array: a second roll-out, and one after
    emptying the pool, give the same bits."""
    problem = load("bench-car-small")["problem"]
    monkeypatch.setenv("DRIFT_THREADS", "2")
    gpmm.release_buffers()
    J1, g1 = evaluate(problem)
    J2, g2 = evaluate(problem)
    gpmm.release_buffers()
    J3, g3 = evaluate(problem)
    assert J1 == J2 == J3 and np.array_equal(g1, g2) and np.array_equal(g1, g3)
