"""The lab's rankings in the result store (``drift.lab.store``) and ``drift diagnose``'s
pieces of logs, fit budget and per-round model files.

* a stored greedy loop decodes to the loop that was computed: tables, verdicts, errors, every
  fit's values and models, the adopted effects, the "none of the above" pointer, a user's
  effect object among the candidates;
* what cannot be named in a key (a random generator) is computed and not stored;
* the committed canary of the study (a tiny loop) recomputes to the same numbers, so a change
  of the lab that alters a ranking's numbers cannot keep using stale stored loops unnoticed;
* the "none of the above" row says where the residual lives: a hidden motor lag in the wheel
  speed / forward speed and the throttle, a hidden steering lag in vy / r and the steering.
"""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest

from drift import cache
from drift.lab import store
from drift.lab.rank import NONE_OF_THE_ABOVE, REFERENCE, greedy, rank_effects
from drift.vehicle import Effect, Param, sigma_s
from lab_helpers import simulated_log

FIT = ("tire_d_front", "tire_d_rear", "motor_force")
QUICK = {"stride": 10, "n_starts": 2, "max_nfev": 8}


class SpringDrag(Effect):
    """A user's effect (not in the library): a drivetrain torque proportional to the wheel speed."""

    name = "spring_drag"
    params = (Param("k", "N m s", 1e-4, 1e-6, 0.01, "drag torque per unit wheel speed"),)

    def resistance(self, v, q, B):
        return 0.0, 0.0, v.k * q.x.omega


def _logs(truth, seed, n=2, T=300):
    rng = np.random.default_rng(seed)
    return [simulated_log(truth, T, rng, episode=i) for i in range(n)]


@pytest.fixture(scope="module")
def hidden_motor_lag():
    nominal = sigma_s()
    truth = nominal.with_effect("motor_lag", tau=0.3)
    return nominal, _logs(truth, 1), _logs(truth, 2)


def test_a_stored_loop_is_the_computed_loop(hidden_motor_lag, tmp_path, monkeypatch):
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    nominal, train, held = hidden_motor_lag
    cands = ["motor_lag", "servo_lag"]
    opts = dict(fit_params=FIT, horizon=10, n_boot=30, fit_options=QUICK, max_rounds=2, misset=True)
    first = store.stored_greedy(nominal, train, held, cands, rng_seed=4, **opts)
    files = list((tmp_path / "results").glob("lab_greedy-*.json"))
    assert len(files) == 1
    again = store.stored_greedy(nominal, train, held, cands, rng_seed=4, **opts)
    direct = greedy(nominal, train, held, cands, rng=np.random.default_rng(4), **opts)
    assert first.adopted == again.adopted == direct.adopted and "motor_lag" in first.adopted
    assert again.model.parameters() == direct.model.parameters()
    assert again.model.effect_names == direct.model.effect_names
    for a, b in zip(again.rankings, direct.rankings):
        pd.testing.assert_frame_equal(a.table.drop(columns="fit_seconds"),
                                      b.table.drop(columns="fit_seconds"))
        assert a.verdict == b.verdict and a.adopted == b.adopted
        assert a.errors == b.errors and a.residual_where == b.residual_where
        for name in b.fits:
            assert a.fits[name].values == b.fits[name].values
            assert a.fits[name].model.parameters() == b.fits[name].model.parameters()
            assert a.fits[name].bic() == b.fits[name].bic()
            pd.testing.assert_series_equal(a.fits[name].scale, b.fits[name].scale, check_names=False)
    # another option, another key: not served the stored loop (the key as stored_greedy makes it)
    def key(seed):
        options = store.loop_key_options({**opts, "rng_seed": seed})
        return store.GREEDY.key(store.greedy_params(nominal, train, held, cands, options))

    assert files[0].name == f"lab_greedy-{key(4)}.json" and key(5) != key(4)


def test_a_users_effect_is_keyed_by_its_source_and_given_back(hidden_motor_lag, tmp_path,
                                                               monkeypatch):
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    nominal, train, held = hidden_motor_lag
    own = SpringDrag()
    opts = dict(fit_params=FIT, horizon=10, n_boot=20, fit_options=QUICK, max_rounds=1)
    key = store.greedy_params(nominal, train, held, ["servo_lag", own], opts)
    assert key is not None and key["candidates"][1]["user_effect"] == "spring_drag"
    first = store.stored_greedy(nominal, train, held, ["servo_lag", own], **opts)
    again = store.stored_greedy(nominal, train, held, ["servo_lag", own], **opts)
    assert again.rankings[0].effects["spring_drag"] is own
    assert again.rankings[0].fits["spring_drag"].model.has_effect("spring_drag")
    assert (again.rankings[0].fits["spring_drag"].values
            == first.rankings[0].fits["spring_drag"].values)


def test_a_random_generator_is_not_data_so_nothing_is_stored(hidden_motor_lag, tmp_path,
                                                              monkeypatch):
    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    nominal, train, held = hidden_motor_lag
    store.stored_greedy(nominal, train, held, ["servo_lag"], fit_params=FIT, horizon=10,
                        n_boot=10, fit_options=QUICK, max_rounds=1, rng=np.random.default_rng(0))
    assert not (tmp_path / "results").exists() or not list((tmp_path / "results").glob("*.json"))


def test_a_stored_fit_is_the_computed_fit(hidden_motor_lag, tmp_path, monkeypatch):
    from drift.lab.fit import fit

    monkeypatch.setenv("DRIFT_RESULTS", str(tmp_path / "results"))
    nominal, train, _ = hidden_motor_lag
    a = store.stored_fit(nominal, train, FIT, k_fit=10, **QUICK)
    b = store.stored_fit(nominal, train, FIT, k_fit=10, **QUICK)
    c = fit(nominal, train, list(FIT), k_fit=10, **QUICK)
    assert len(list((tmp_path / "results").glob("lab_fit-*.json"))) == 1
    assert a.values == b.values == c.values and b.cost == c.cost
    assert b.model.parameters() == c.model.parameters() and b.options == c.options


# --- the canary: a tiny loop committed in data/results/canary/ ----------------------------------

def tiny_loop_inputs():
    nominal = sigma_s()
    truth = nominal.with_effect("servo_lag", tau=0.12)
    return nominal, _logs(truth, 11, T=200), _logs(truth, 12, T=200), ["servo_lag", "latency"], \
        dict(fit_params=FIT, horizon=10, n_boot=20, fit_options=QUICK, max_rounds=1, misset=True)


def _comparable(tree):
    """The data tree without measured times (not numbers of the computation)."""
    if isinstance(tree, dict):
        return {k: _comparable(v) for k, v in tree.items() if k not in ("seconds", "fit_seconds")}
    if isinstance(tree, list):
        return [_comparable(v) for v in tree]
    return tree


def test_the_committed_tiny_loop_recomputes_to_the_same_numbers():
    nominal, train, held, cands, opts = tiny_loop_inputs()
    params = store.greedy_params(nominal, train, held, cands, opts)
    path = cache.canary_dir() / f"lab_greedy-{store.GREEDY.key(params)}.json"
    assert path.is_file(), (
        f"no committed canary {path.name} for the stored lab loops at NUMERICS "
        f"{store.NUMERICS!r}: if the lab's numbers are meant to change, bump drift.lab.store."
        f"NUMERICS, write it with `python -c 'import test_lab_store as t; t.write_canary()'` "
        f"(from tests/) and recompute the notebooks' stored loops (make results)")
    stored = cache.read_file(path)["data"]
    fresh, arrays = cache.to_tree(store.history_to_data(greedy(nominal, train, held, cands, **opts)))
    fresh = cache.decode_tree(fresh, arrays)
    stored = cache.decode_tree(stored, np.load(path.with_suffix(".npz")) if
                               path.with_suffix(".npz").is_file() else {})
    diff = cache.differences(_comparable(stored), _comparable(fresh))
    assert not diff, "the lab's numbers changed (bump drift.lab.store.NUMERICS): " + "; ".join(diff)


def write_canary():
    nominal, train, held, cands, opts = tiny_loop_inputs()
    params = store.greedy_params(nominal, train, held, cands, opts)
    hist = greedy(nominal, train, held, cands, **opts)
    cache.write_file(cache.canary_dir(), "lab_greedy", params, store.NUMERICS,
                     store.history_to_data(hist), {"note": "tests/test_lab_store.py tiny loop"})


# --- "none of the above": where the residual lives -----------------------------------------------

@pytest.mark.parametrize("hidden, values, decoy, states, command", [
    ("motor_lag", {"tau": 0.3}, "servo_lag", {"omega", "vx"}, "throttle"),
    ("servo_lag", {"tau": 0.15}, "motor_deadband", {"vy", "r"}, "steering"),
])
def test_none_of_the_above_says_where_the_residual_lives(hidden, values, decoy, states, command):
    nominal = sigma_s()
    truth = nominal.with_effect(hidden, **values)
    r = rank_effects(nominal, _logs(truth, 1, T=400), _logs(truth, 2), [decoy], fit_params=FIT,
                     horizon=10, n_boot=30, fit_options=QUICK)
    assert r.library_incomplete, r.verdict
    where = r.residual_where
    row = r.table.set_index("effect").loc[NONE_OF_THE_ABOVE]
    assert where and where in row["parameters"]
    top_state = where.split("it lives in ", 1)[1].split(" ", 1)[0]
    assert top_state in states, where
    top_inputs = where.split("it depends most on ", 1)[1].split(" (without", 1)[0].split(", ")
    assert len(top_inputs) == 3 and any(b.startswith(command) for b in top_inputs), where
    assert "it is concentrated at" in where


def test_a_model_file_whose_values_are_valid_only_together_loads():
    """Setting a re-fitted peak friction before the CoM height that goes with it passes through
    an invalid combination; the model file still loads (built at once) and equals the model."""
    from drift.lab.model_io import model_dict, model_from_dict

    m = sigma_s().with_effect("load_transfer", cog_height=0.02).with_parameters(
        {"tire_d_front": 2.15, "tire_d_rear": 2.15})
    back = model_from_dict(model_dict(m))
    assert back == m and back.parameters() == m.parameters()
    with pytest.raises(ValueError, match="too high"):            # invalid as a whole: refused
        bad = model_dict(m)
        bad["parameters"]["load_transfer.cog_height"] = 0.06
        model_from_dict(bad)


def test_the_default_candidates_are_keyed_by_name(hidden_motor_lag, monkeypatch):
    """A loop with the default candidates (None) has the key of the explicit list of library
    effects the model lacks, so an effect added to the library later gives another key instead
    of serving a loop computed without it."""
    import drift.lab.store as store_mod

    nominal, train, held = hidden_motor_lag
    explicit = [n for n in store_mod.EFFECTS if n not in nominal.effect_names]
    key = store.greedy_params(nominal, train, held, None, {"max_rounds": 1})
    assert key == store.greedy_params(nominal, train, held, explicit, {"max_rounds": 1})
    monkeypatch.setattr(store_mod, "EFFECTS", {**store_mod.EFFECTS, "spring_drag": SpringDrag()})
    assert store.greedy_params(nominal, train, held, None, {"max_rounds": 1}) != key
