"""The compiled kernels of drift.mm.kernels against numpy: the vectorised exp to 1 ulp of glibc's,
its ends of the range, and one pair's fused products against the dense matrix they replace."""

import numpy as np
import pytest

from drift.mm import kernels


def test_exp_within_one_ulp_of_numpy():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-708.0, 709.0, 200_000), rng.uniform(-5.0, 5.0, 200_000),
                        [-708.0, 0.0, -0.0, 1e-300, 709.0]])
    ours, ref = kernels.vexp(x), np.exp(x)
    ulps = np.abs(ours - ref) / np.spacing(ref)
    assert ulps.max() <= 1.0
    assert np.mean(ulps == 0) > 0.9                   # most values are glibc's to the bit


def test_exp_ends_of_the_range():
    x = np.array([np.nan, np.inf, -np.inf, -708.5, -1e4, 710.0])
    out = kernels.vexp(x)
    assert np.isnan(out[0])
    assert out[1] == np.inf and out[5] == np.inf
    assert np.all(out[2:5] == 0.0)                    # flushed to zero below -708


@pytest.mark.parametrize("na,nb", [(37, 53), (4, 4), (9, 1)])
def test_pair_products_equal_the_dense_matrix(na, nb):
    rng = np.random.default_rng(na)
    D = 3
    PT, ga = 0.3 * rng.standard_normal((na, D)), rng.standard_normal(na) - 2.0
    PbT, gb = 0.3 * rng.standard_normal((D, nb)), rng.standard_normal(nb) - 2.0
    ZbT, Za = rng.standard_normal((D + 1, nb)), rng.standard_normal((na, D + 1))
    QZ, QtZaT = np.empty((na, D + 1)), np.empty((D + 1, nb))
    kernels.pair_products(PT, ga, PbT, gb, ZbT, Za, QZ, QtZaT, True)
    Q = np.exp(ga[:, None] + gb[None, :] + PT @ PbT)
    np.testing.assert_allclose(QZ, Q @ ZbT.T, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(QtZaT, (Q.T @ Za).T, rtol=1e-13, atol=1e-14)


def test_pair_latent_equals_the_dense_matrix():
    """A diagonal pair: Q_aa = exp(ga + gb + P T P^T) with T symmetric and ga - gb constant is
    symmetric, as is biK; the kernel computes its lower triangle only."""
    rng = np.random.default_rng(1)
    n, D = 41, 4
    P, L = 0.5 * rng.standard_normal((n, D)), rng.standard_normal((D, D))
    PT, PaT = P @ (0.2 * (L + L.T)), np.ascontiguousarray(P.T)
    gb = rng.standard_normal(n) - 2.0
    ga = gb - 0.3
    B = rng.standard_normal((n, n))
    beta, biK = rng.standard_normal(n), B + B.T
    Qb, Gr, GP = np.empty(n), np.empty(n), np.empty((n, D))
    total = kernels.pair_latent(PT, ga, PaT, gb, beta, biK, Qb, Gr, GP)
    Q = np.exp(ga[:, None] + gb[None, :] + PT @ PaT)
    G = biK * Q
    np.testing.assert_allclose(Qb, Q @ beta, rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(Gr, G.sum(axis=1), rtol=1e-13, atol=1e-14)
    np.testing.assert_allclose(GP, G @ PaT.T, rtol=1e-13, atol=1e-14)
    assert total == pytest.approx(G.sum(), rel=1e-13)


def test_freshly_compiled_and_cached_kernels_give_the_same_bits(tmp_path):
    """The first process after an install compiles the kernels, later ones load them from the
    cache: both must compute the same bits (a reassociated sum inlined into its callers did
    not), or results would depend on which process computed them."""
    import os
    import subprocess
    import sys

    code = ("import numpy as np, sys\n"
            "from drift.mm.bench_problem import evaluate, load\n"
            "J, g = evaluate(load('bench-car-small')['problem'])\n"
            "np.save(sys.argv[1], np.concatenate([[J], g]))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba"))
    outs = []
    for k in range(2):                                # compiles and caches, then loads
        out = tmp_path / f"bits{k}.npy"
        subprocess.run([sys.executable, "-c", code, str(out)], env=env, check=True)
        outs.append(np.load(out))
    assert any((tmp_path / "numba").rglob("*.nbc"))   # the second run had a cache to load
    assert np.array_equal(outs[0], outs[1])
