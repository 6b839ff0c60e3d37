"""GP regression (drift.gp.regression): gradients, dense posterior, training, errors."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from drift.gp import GPFitError, GPModel, fit, hypcurb_and_grad, nlml_and_grad, se_kernel
from drift.gp import regression


def _data(rng: np.random.Generator, n: int = 15, D: int = 3) -> tuple[np.ndarray, np.ndarray]:
    X = rng.normal(size=(n, D)) * np.linspace(0.5, 2.0, D)
    y = np.sin(X @ np.linspace(1.0, -0.5, D)) + 0.1 * rng.normal(size=n)
    return X, y


def _central_difference(fun, x: np.ndarray, h: float = 1e-6) -> np.ndarray:
    grad = np.empty_like(x)
    for i in range(x.size):
        step = np.zeros_like(x)
        step[i] = h
        grad[i] = (fun(x + step) - fun(x - step)) / (2.0 * h)
    return grad


class LinearPrior:
    """Prior mean ``X @ A + b``: the slow obvious stand-in for any mean function."""

    def __init__(self, A: np.ndarray, b: np.ndarray) -> None:
        self.A, self.b = A, b

    def predict_mean(self, Xs: np.ndarray) -> np.ndarray:
        return Xs @ self.A + self.b


class SinePrior:
    """Prior mean ``sin(x_0)`` for one output."""

    def predict_mean(self, Xs: np.ndarray) -> np.ndarray:
        return np.sin(Xs[:, :1])


# ----------------------------------------------------------------------------- kernel


def test_se_kernel_matches_per_pair_formula():
    rng = np.random.default_rng(1)
    X1, X2 = rng.normal(size=(4, 3)), rng.normal(size=(5, 3))
    lh = np.array([0.1, -0.4, 0.7, 0.3, -2.0])
    ell, sf2 = np.exp(lh[:3]), np.exp(2 * lh[3])
    dense = np.array([[sf2 * np.exp(-0.5 * np.sum(((x - z) / ell) ** 2)) for z in X2] for x in X1])
    np.testing.assert_allclose(se_kernel(X1, X2, lh), dense, rtol=1e-14, atol=0)


# ----------------------------------------------------------------------------- gradients


@pytest.mark.parametrize("lh", [
    np.array([0.2, -0.3, 0.5, -0.1, -2.0]),
    np.array([-1.5, 1.0, 2.0, 0.8, -0.7]),
    np.array([0.0, 0.0, 0.0, -1.0, -4.0]),
])
def test_nlml_gradient_matches_central_differences(lh):
    X, y = _data(np.random.default_rng(2))
    value, grad = nlml_and_grad(lh, X, y)
    fd = _central_difference(lambda t: nlml_and_grad(t, X, y)[0], lh)
    assert np.isfinite(value)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7 * max(1.0, abs(value)))


def test_hypcurb_gradient_matches_central_differences_with_active_penalty():
    X, y = _data(np.random.default_rng(3))
    curb = dict(curb_std=np.array([0.5, 1.0, 2.0]), curb_ls=5.0, curb_snr=50.0, p=30)
    # length scale 0 and the signal-to-noise ratio just past their curbs (u = 1.05, v = 1.03)
    lh = np.array([np.log(0.5) + 1.05 * np.log(5.0), -0.4, 0.3, 0.8, 0.8 - 1.03 * np.log(50.0)])
    f, grad = hypcurb_and_grad(lh, X, y, **curb)
    nlml, dnlml = nlml_and_grad(lh, X, y)
    assert f - nlml > 5.0, "the test point must make the penalty matter"
    assert np.all(np.abs(grad - dnlml)[[0, 3, 4]] > 10.0)
    fd = _central_difference(lambda t: hypcurb_and_grad(t, X, y, **curb)[0], lh)
    np.testing.assert_allclose(grad, fd, rtol=1e-6, atol=1e-7)


def test_hypcurb_penalty_is_zero_at_curb_centre():
    X, y = _data(np.random.default_rng(4))
    std = np.array([0.5, 1.0, 2.0])
    lh = np.concatenate([np.log(std), [0.0, 0.0]])  # log sf = log sn: second penalty zero too
    f, grad = hypcurb_and_grad(lh, X, y, curb_std=std)
    nlml, dnlml = nlml_and_grad(lh, X, y)
    assert f == nlml
    np.testing.assert_array_equal(grad, dnlml)


# ----------------------------------------------------------------------------- posterior


@pytest.fixture
def model_and_dense():
    rng = np.random.default_rng(5)
    n, D, E = 25, 2, 2
    X = rng.uniform(-2, 2, size=(n, D))
    Y = np.column_stack([np.sin(X[:, 0]) * X[:, 1], np.cos(X[:, 1])]) + 0.05 * rng.normal(size=(n, E))
    log_hyp = np.array([[0.2, -0.3], [0.5, 0.1], [0.0, -0.5], [-2.5, -3.0]])
    prior = LinearPrior(np.array([[0.3, -0.1], [0.2, 0.4]]), np.array([0.5, -1.0]))
    model = GPModel(X, Y, log_hyp, prior)
    return model, X, Y, log_hyp, prior


def test_posterior_matches_dense_solve(model_and_dense):
    model, X, Y, log_hyp, prior = model_and_dense
    Xs = np.random.default_rng(6).uniform(-3, 3, size=(7, 2))
    mean, var = model.predict(Xs)
    for a in range(2):
        K = se_kernel(X, X, log_hyp[:, a]) + np.exp(2 * log_hyp[3, a]) * np.eye(len(X))
        Ks = se_kernel(Xs, X, log_hyp[:, a])
        r = Y[:, a] - prior.predict_mean(X)[:, a]
        dense_mean = prior.predict_mean(Xs)[:, a] + Ks @ np.linalg.solve(K, r)
        dense_var = np.exp(2 * log_hyp[2, a]) - np.einsum("ij,ji->i", Ks, np.linalg.solve(K, Ks.T))
        np.testing.assert_allclose(mean[:, a], dense_mean, rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(var[:, a], dense_var, rtol=1e-8, atol=1e-12)
        np.testing.assert_allclose(model.beta[:, a], np.linalg.solve(K, r), rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(model.iK[a], np.linalg.inv(K), rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(model.L[a] @ model.L[a].T, K, rtol=1e-13, atol=1e-14)
    np.testing.assert_array_equal(model.predict_mean(Xs), mean)
    np.testing.assert_array_equal(model.iK, np.swapaxes(model.iK, 1, 2))
    assert np.all(var >= 0) and np.all(var <= model.signal_var)


def test_model_nlml_matches_dense_and_nlml_and_grad(model_and_dense):
    model, X, Y, log_hyp, prior = model_and_dense
    nlml = model.nlml()
    assert nlml.shape == (2,)
    for a in range(2):
        K = se_kernel(X, X, log_hyp[:, a]) + np.exp(2 * log_hyp[3, a]) * np.eye(len(X))
        r = Y[:, a] - prior.predict_mean(X)[:, a]
        dense = 0.5 * r @ np.linalg.solve(K, r) + 0.5 * np.linalg.slogdet(K)[1] + 0.5 * len(X) * np.log(2 * np.pi)
        np.testing.assert_allclose(nlml[a], dense, rtol=1e-11)
        np.testing.assert_allclose(nlml[a], nlml_and_grad(log_hyp[:, a], X, r)[0], rtol=1e-13)


def test_derived_hyperparameters_and_far_field(model_and_dense):
    model, X, _, log_hyp, prior = model_and_dense
    np.testing.assert_allclose(model.lengthscales, np.exp(log_hyp[:2]), rtol=1e-15)
    np.testing.assert_allclose(model.signal_var, np.exp(2 * log_hyp[2]), rtol=1e-15)
    np.testing.assert_allclose(model.noise_var, np.exp(2 * log_hyp[3]), rtol=1e-15)
    far = np.array([[100.0, -100.0]])
    mean, var = model.predict(far)
    np.testing.assert_allclose(mean, prior.predict_mean(far), rtol=1e-14)
    np.testing.assert_allclose(var[0], model.signal_var, rtol=1e-14)


def test_model_is_immutable_and_with_data_returns_new_model(model_and_dense):
    model, X, Y, log_hyp, prior = model_and_dense
    with pytest.raises(ValueError, match="read-only"):
        model.X[0, 0] = 1.0
    with pytest.raises(ValueError, match="read-only"):
        model.beta[0, 0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        model.log_hyp = log_hyp
    new = model.with_data(X[:10], Y[:10] + 1.0)
    assert new is not model and new.n == 10 and model.n == 25
    np.testing.assert_array_equal(new.log_hyp, model.log_hyp)
    assert new.prior_mean is prior
    np.testing.assert_array_equal(model.Y, Y)


# ----------------------------------------------------------------------------- training


def _sample_gp(rng: np.random.Generator, n: int, true_log_hyp: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    D, E = true_log_hyp.shape[0] - 2, true_log_hyp.shape[1]
    X = rng.uniform(-3, 3, size=(n, D))
    Y = np.empty((n, E))
    for a in range(E):
        K = se_kernel(X, X, true_log_hyp[:, a]) + 1e-8 * np.eye(n)
        Y[:, a] = np.linalg.cholesky(K) @ rng.standard_normal(n)
        Y[:, a] += np.exp(true_log_hyp[D + 1, a]) * rng.standard_normal(n)
    return X, Y


def test_fit_recovers_hyperparameters_of_sampled_gp():
    true = np.log(np.array([[0.7, 2.0], [1.5, 0.5], [1.0, 0.5], [0.1, 0.05]]))
    rng = np.random.default_rng(0)
    X, Y = _sample_gp(rng, 300, true)
    model = fit(X, Y, rng=rng, restarts=2)
    np.testing.assert_allclose(model.lengthscales, np.exp(true[:2]), rtol=0.3)
    np.testing.assert_allclose(np.sqrt(model.noise_var), np.exp(true[3]), rtol=0.3)
    # the optimizer stopped at a stationary point of the curbed evidence
    for a in range(2):
        _, grad = hypcurb_and_grad(model.log_hyp[:, a], X, Y[:, a], curb_std=np.std(X, axis=0, ddof=1),
                                   curb_ls=100.0, curb_snr=1000.0)
        assert np.max(np.abs(grad)) < 1e-2


def test_fit_is_deterministic_and_restarts_never_worsen():
    rng = np.random.default_rng(7)
    X, y = _data(rng, n=40, D=2)
    Y = y[:, None]
    one = fit(X, Y, rng=np.random.default_rng(1), restarts=1)
    three = fit(X, Y, rng=np.random.default_rng(1), restarts=3)
    again = fit(X, Y, rng=np.random.default_rng(1), restarts=3)
    np.testing.assert_array_equal(three.log_hyp, again.log_hyp)
    std = np.std(X, axis=0, ddof=1)

    def objective(m):
        return hypcurb_and_grad(m.log_hyp[:, 0], X, y, curb_std=std, curb_ls=100.0, curb_snr=1000.0)[0]

    assert objective(three) <= objective(one)


def test_fit_initial_point_is_trainGP_when_not_optimized():
    rng = np.random.default_rng(8)
    X, y = _data(rng, n=30, D=2)
    Y = np.column_stack([y, 2.0 * y])
    model = fit(X, Y, rng=rng, max_iter=1, restarts=1)
    # one L-BFGS-B iteration moves away from, but stays near, the trainGP point
    init = np.vstack([np.log(np.std(X, axis=0, ddof=1))[:, None].repeat(2, axis=1),
                      np.log(np.std(Y, axis=0, ddof=1)), np.log(np.std(Y, axis=0, ddof=1) / 10)])
    assert np.all(np.abs(model.log_hyp - init) < 3.0)
    assert not np.array_equal(model.log_hyp, init)


def test_fit_with_fixed_noise_pins_sn():
    rng = np.random.default_rng(9)
    X, y = _data(rng, n=30, D=2)
    model = fit(X, np.column_stack([y, -y]), rng=rng, fixed_noise_std=0.2, restarts=1)
    np.testing.assert_allclose(np.sqrt(model.noise_var), [0.2, 0.2], rtol=1e-15)


def test_fit_with_prior_mean_reverts_to_it_far_from_data_and_fits_near():
    rng = np.random.default_rng(10)
    X = rng.uniform(-1, 1, size=(40, 1))
    truth = lambda x: np.sin(x[:, :1]) + 0.3 + 0.2 * x[:, :1] ** 2  # noqa: E731
    Y = truth(X) + 0.01 * rng.normal(size=(40, 1))
    prior = SinePrior()
    model = fit(X, Y, rng=rng, prior_mean=prior, restarts=2)
    assert model.prior_mean is prior
    far = np.array([[25.0], [-40.0]])
    np.testing.assert_allclose(model.predict_mean(far), prior.predict_mean(far), rtol=0, atol=1e-12)
    near = np.linspace(-0.9, 0.9, 11)[:, None]
    mean, var = model.predict(near)
    np.testing.assert_allclose(mean, truth(near), atol=0.03)
    assert np.all(var < 0.01 * model.signal_var)


def test_forward_transfer_with_gp_prior_mean():
    """The real-world GP's prior mean is the simulator GP's posterior mean."""
    rng = np.random.default_rng(11)
    Xs = np.linspace(-30.0, 30.0, 80)[:, None]
    sim = fit(Xs, np.sin(Xs / 3.0) + 0.01 * rng.normal(size=(80, 1)), rng=rng, restarts=1)
    Xr = rng.uniform(-1, 1, size=(30, 1))
    real_truth = lambda x: np.sin(x / 3.0) + 0.4 * np.sin(3.0 * x)  # noqa: E731
    real = fit(Xr, real_truth(Xr) + 0.01 * rng.normal(size=(30, 1)), rng=rng, prior_mean=sim, restarts=1)
    assert real.prior_mean is sim
    # where only the simulator has data, the real-world GP is the simulator GP
    away = np.array([[20.0], [-25.0]])
    np.testing.assert_allclose(real.predict_mean(away), sim.predict_mean(away), rtol=0, atol=1e-12)
    np.testing.assert_allclose(real.predict_mean(away), np.sin(away / 3.0), atol=0.05)
    # on its own data it learns the difference
    near = np.linspace(-0.8, 0.8, 9)[:, None]
    np.testing.assert_allclose(real.predict_mean(near), real_truth(near), atol=0.03)


def test_fit_zero_targets_keeps_floored_initial_point(caplog):
    rng = np.random.default_rng(12)
    X, y = _data(rng, n=20, D=2)
    Y = np.column_stack([y, np.zeros(20)])
    with caplog.at_level(logging.WARNING, logger="drift.gp.regression"):
        model = fit(X, Y, rng=rng, restarts=1)
    assert "output 1: residual targets are all zero" in caplog.text
    np.testing.assert_allclose(np.sqrt(model.signal_var[1]), regression.STD_FLOOR, rtol=1e-14)
    np.testing.assert_allclose(np.sqrt(model.noise_var[1]), regression.STD_FLOOR / 10, rtol=1e-14)
    mean, var = model.predict(X[:5] + 0.1)
    np.testing.assert_array_equal(mean[:, 1], 0.0)
    assert np.all(var[:, 1] <= regression.STD_FLOOR**2)


def test_fit_constant_nonzero_targets_and_constant_input_column():
    rng = np.random.default_rng(13)
    X = np.column_stack([rng.uniform(-2, 2, size=30), np.full(30, 3.0)])  # column 1 constant
    Y = np.column_stack([np.full(30, 5.0), np.cos(X[:, 0])])
    model = fit(X, Y, rng=rng, restarts=1)
    assert np.all(np.isfinite(model.log_hyp))
    mean = model.predict_mean(X[:10])
    np.testing.assert_allclose(mean[:, 0], 5.0, atol=1e-3)
    np.testing.assert_allclose(mean[:, 1], Y[:10, 1], atol=1e-2)


# ----------------------------------------------------------------------------- factorization failures


def test_jitter_retry_on_duplicated_inputs_without_noise():
    X = np.array([[0.0, 0.0]] * 3 + [[100.0, 100.0]] * 2)
    y = np.array([1.0, 2.0, 3.0, -1.0, -2.0])
    log_hyp = np.array([[0.0], [0.0], [np.log(2.0)], [np.log(1e-12)]])  # sf = 2, sn^2 lost in 4 + sn^2
    K = se_kernel(X, X, log_hyp[:, 0]) + 1e-24 * np.eye(5)
    with pytest.raises(np.linalg.LinAlgError):
        np.linalg.cholesky(K)  # precondition: the plain factorization fails
    model = GPModel(X, y[:, None], log_hyp)
    assert model.jitter[0] == 1e-10 * 4.0
    mean = model.predict_mean(np.array([[0.0, 0.0], [100.0, 100.0]]))
    # the means of the duplicated targets, up to the jitter's (cond ~ 1e10) round-off
    np.testing.assert_allclose(mean[:, 0], [2.0, -1.5], rtol=1e-5)


def test_cholesky_failure_after_all_jitters_names_output_and_condition(monkeypatch):
    calls = []

    def failing_cholesky(K):
        calls.append(K.copy())
        raise np.linalg.LinAlgError("not positive definite")

    monkeypatch.setattr(regression.np.linalg, "cholesky", failing_cholesky)
    X = np.array([[0.0], [1.0], [2.0]])
    log_hyp = np.zeros((3, 2))
    with pytest.raises(GPFitError, match=r"output 0: Cholesky .* failed even with jitter 1e-06 sf\^2 "
                                         r"\(condition number [0-9.e+]+\)"):
        GPModel(X, np.ones((3, 2)), log_hyp)
    assert len(calls) == 1 + len(regression.JITTER_FACTORS)
    diag_added = [np.diag(c - calls[0]) for c in calls[1:]]
    np.testing.assert_allclose(diag_added, [[j] * 3 for j in regression.JITTER_FACTORS], rtol=1e-6)


def test_overflowing_signal_variance_is_a_clear_error():
    X = np.array([[0.0], [1.0]])
    with pytest.raises(GPFitError, match="output 1: K \\+ sn\\^2 I is not finite"):
        GPModel(X, np.ones((2, 2)), np.array([[0.0, 0.0], [0.0, 400.0], [-1.0, -1.0]]))


def test_fit_fails_clearly_when_every_start_fails():
    rng = np.random.default_rng(14)
    X, y = _data(rng, n=10, D=1)
    init = np.array([[0.0, 0.0], [0.0, 400.0], [-2.0, -2.0]])
    with pytest.raises(GPFitError, match="output 1: the evidence could not be evaluated"):
        fit(X, np.column_stack([y, y]), rng=rng, init_log_hyp=init, restarts=2)


# ----------------------------------------------------------------------------- bad input


def _good():
    rng = np.random.default_rng(15)
    X = rng.normal(size=(20, 3))
    Y = rng.normal(size=(20, 2))
    return X, Y, np.zeros((5, 2))


def _set(which: int, index: tuple[int, int], value: float):
    """An edit of ``(X, Y, log_hyp)`` that puts ``value`` at ``index`` of array ``which``."""
    def edit(*arrays):
        arrays[which][index] = value
        return arrays
    return edit


@pytest.mark.parametrize("change, error, message", [
    (_set(0, (3, 1), np.nan), ValueError, "X contains NaN at row 3, column 1"),
    (_set(1, (17, 1), np.inf), ValueError, "Y contains inf at row 17, column 1"),
    (_set(2, (0, 1), np.nan), ValueError, "log_hyp contains NaN at row 0, column 1"),
    (lambda X, Y, H: (X[:, 0], Y, H), ValueError, r"X must be 2-D, got shape \(20,\)"),
    (lambda X, Y, H: (X, Y[:, 0], H), ValueError, r"Y must be 2-D, got shape \(20,\)"),
    (lambda X, Y, H: (X, Y[:19], H), ValueError, "Y has 19 rows but X has 20"),
    (lambda X, Y, H: (X, Y, H[:4]), ValueError, r"log_hyp must have shape \(D\+2, E\) = \(5, 2\), got \(4, 2\)"),
    (lambda X, Y, H: (X[:0], Y[:0], H), ValueError, "X has no rows"),
    (lambda X, Y, H: (X.astype(complex), Y, H), TypeError, "X must be a real numeric array, got dtype complex128"),
    (lambda X, Y, H: (X.astype(str), Y, H), TypeError, "X must be a real numeric array, got dtype <U"),
])
def test_gpmodel_rejects_bad_input(change, error, message):
    X, Y, H = change(*_good())
    with pytest.raises(error, match=message):
        GPModel(X, Y, H)


def test_gpmodel_rejects_bad_prior_mean():
    X, Y, H = _good()
    with pytest.raises(TypeError, match="prior_mean must be None or have a predict_mean method, got int"):
        GPModel(X, Y, H, prior_mean=3)
    with pytest.raises(ValueError, match=r"prior_mean.predict_mean returned shape \(20, 3\), expected \(20, 2\)"):
        GPModel(X, Y, H, prior_mean=LinearPrior(np.zeros((3, 3)), np.zeros(3)))
    with pytest.raises(ValueError, match=r"prior_mean.predict_mean\(X\) contains NaN at row 0, column 1"):
        GPModel(X, Y, H, prior_mean=LinearPrior(np.zeros((3, 2)), np.array([0.0, np.nan])))


def test_predict_rejects_bad_test_inputs():
    model = GPModel(*_good())
    with pytest.raises(ValueError, match=r"Xs must have D = 3 columns, got 2 \(shape \(4, 2\)\)"):
        model.predict(np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"Xs must be 2-D, got shape \(3,\)"):
        model.predict_mean(np.zeros(3))
    Xs = np.zeros((4, 3))
    Xs[2, 0] = -np.inf
    with pytest.raises(ValueError, match="Xs contains inf at row 2, column 0"):
        model.predict(Xs)


def test_nlml_and_hypcurb_reject_bad_input():
    X, Y, _ = _good()
    lh = np.zeros(5)
    y = Y[:, 0].copy()
    with pytest.raises(ValueError, match="y has 19 entries but X has 20 rows"):
        nlml_and_grad(lh, X, y[:19])
    with pytest.raises(ValueError, match="log_hyp_col must have D\\+2 = 5 entries for D = 3, got 4"):
        nlml_and_grad(lh[:4], X, y)
    y[4] = np.nan
    with pytest.raises(ValueError, match="y contains NaN at index 4"):
        nlml_and_grad(lh, X, y)
    y = Y[:, 0]
    with pytest.raises(ValueError, match="curb_std must be positive"):
        hypcurb_and_grad(lh, X, y, curb_std=np.array([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="curb_std must be a scalar or have D = 3 entries, got 2"):
        hypcurb_and_grad(lh, X, y, curb_std=np.ones(2))
    with pytest.raises(ValueError, match="curb_ls must be a finite number > 1"):
        hypcurb_and_grad(lh, X, y, curb_std=1.0, curb_ls=1.0)
    with pytest.raises(ValueError, match="curb_snr must be a finite number > 1"):
        hypcurb_and_grad(lh, X, y, curb_std=1.0, curb_snr=np.inf)
    with pytest.raises(ValueError, match="p must be an even integer >= 2"):
        hypcurb_and_grad(lh, X, y, curb_std=1.0, p=3)
    with pytest.raises(ValueError, match="X1 has 3 columns but X2 has 2"):
        se_kernel(X, X[:, :2], lh)


def test_fit_rejects_bad_input():
    X, Y, _ = _good()
    rng = np.random.default_rng(0)
    bad = X.copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError, match="X contains NaN at row 5, column 2"):
        fit(bad, Y, rng=rng)
    with pytest.raises(ValueError, match="fit needs at least 2 training points, got 1"):
        fit(X[:1], Y[:1], rng=rng)
    with pytest.raises(ValueError, match="Y has 20 rows but X has 10"):
        fit(X[:10], Y, rng=rng)
    with pytest.raises(TypeError, match="rng must be a numpy.random.Generator, got int"):
        fit(X, Y, rng=0)
    with pytest.raises(ValueError, match="restarts must be an integer >= 1, got 0"):
        fit(X, Y, rng=rng, restarts=0)
    with pytest.raises(ValueError, match="max_iter must be an integer >= 1"):
        fit(X, Y, rng=rng, max_iter=0)
    with pytest.raises(ValueError, match="fixed_noise_std must be a positive finite number, got 0.0"):
        fit(X, Y, rng=rng, fixed_noise_std=0.0)
    with pytest.raises(ValueError, match=r"init_log_hyp must have shape \(D\+2, E\) = \(5, 2\), got \(5, 1\)"):
        fit(X, Y, rng=rng, init_log_hyp=np.zeros((5, 1)))
    with pytest.raises(ValueError, match="curb_snr must be a finite number > 1"):
        fit(X, Y, rng=rng, curb_snr=0.5)
    with pytest.raises(TypeError, match="prior_mean must be None or have a predict_mean method"):
        fit(X, Y, rng=rng, prior_mean=object())


# ----------------------------------------------------------------------------- benchmark case


def test_bench_case_reads_bench_car_dynamics_data(reference_dir):
    case = regression.bench_case_training()
    X, Y = case.setup()
    assert X.shape == (200, 5) and Y.shape == (200, 4)
    assert X.dtype == np.float64 and np.all(np.isfinite(X)) and np.all(np.isfinite(Y))


@pytest.mark.slow
def test_bench_case_fit_beats_reference_hyperparameters(bench_reference):
    case = regression.bench_case_training()
    X, Y = case.setup()
    model = case.run((X, Y))
    ref_hyp = np.asarray(bench_reference["cases"][0]["inputs"]["dyn_hyp"])
    std = np.std(X, axis=0, ddof=1)
    for a in range(4):
        def f(lh):
            return hypcurb_and_grad(lh, X, Y[:, a], curb_std=std, curb_ls=100.0, curb_snr=1000.0)[0]
        assert f(model.log_hyp[:, a]) <= f(ref_hyp[:, a])
