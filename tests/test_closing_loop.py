"""Closing the loop: the lab's model as a file (drift.lab.model_io), loaded as Σc by the car runs
(drift.studies.car_rw.sim_world) and compared (drift.studies.lab_loop)."""

import hashlib
import json

import numpy as np
import pytest

from drift.lab.model_io import load_model, model_dict, save_model
from drift.studies import car_rw, car_sim, lab_loop
from drift.vehicle import Model
from drift.vehicle.worlds import SIGMA_C_PERTURBATION, SIGMA_C_PROCESS_NOISE, NoisyModel, sigma_c


def _lab_like_model() -> Model:
    """A model as the lab returns one: Σc's effects plus adopted ones, odd fitted values."""
    return (sigma_c().model.with_effect("motor_deadband", threshold=0.2060064151417663)
            .with_effect("friction_change", mu_scale=0.4383426346624375)
            .with_parameters({"tire_b_front": 3.649304223484901, "motor_force": 23.75807039300833}))


def test_model_file_round_trips_effects_order_and_every_bit(tmp_path):
    model = _lab_like_model()
    path = save_model(tmp_path / "m.json", model, description="d", source="s")
    back = load_model(path)
    assert isinstance(back, Model) and back == model
    assert back.effect_names == model.effect_names
    assert back.parameters() == model.parameters()          # exact, not approximate
    noisy = lab_loop.lab_sigma_c(model)
    back = load_model(save_model(tmp_path / "n.json", noisy))
    assert isinstance(back, NoisyModel) and back == noisy
    data = json.loads((tmp_path / "n.json").read_text())
    assert data["effects"][-2:] == ["motor_deadband", "friction_change"]
    assert data["process_noise"] == dict(SIGMA_C_PROCESS_NOISE)


def test_model_file_bad_input_is_named(tmp_path):
    good = model_dict(_lab_like_model())
    cases = {
        "unknown key": ({**good, "extra": 1}, ValueError, "extra"),
        "no effects": ({k: v for k, v in good.items() if k != "effects"}, ValueError, "effects"),
        "unknown effect": ({**good, "effects": good["effects"] + ["warp_drive"]}, KeyError, "warp_drive"),
        "unknown parameter": ({**good, "parameters": {**good["parameters"], "flux": 1.0}},
                              KeyError, "flux"),
        "out of bounds": ({**good, "parameters": {**good["parameters"], "mass": -1.0}},
                          ValueError, "mass"),
        "not a number": ({**good, "parameters": {**good["parameters"], "mass": "heavy"}},
                         ValueError, "mass"),
        "nan": ({**good, "parameters": {**good["parameters"], "mass": float("nan")}},
                ValueError, "mass"),
    }
    for label, (data, error, word) in cases.items():
        path = tmp_path / f"{label.replace(' ', '_')}.json"
        path.write_text(json.dumps(data))
        with pytest.raises(error, match=word):
            load_model(path)
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(ValueError, match="broken.json is not valid JSON"):
        load_model(tmp_path / "broken.json")
    with pytest.raises(FileNotFoundError, match="missing.json"):
        load_model(tmp_path / "missing.json")
    with pytest.raises(TypeError):
        save_model(tmp_path / "x.json", object())


def test_sim_world_is_sigma_c_unless_a_model_file_is_named(tmp_path):
    cfg = car_rw.RealWorldConfig(H=20)
    default = car_rw.sim_world(cfg)
    assert default.world == sigma_c(perturbation_scale=0.0) and default.task == car_sim.sigma_c_world(cfg.car_config()).task
    plus = lab_loop.lab_sigma_c(_lab_like_model())
    path = save_model(tmp_path / "plus.json", plus)
    world = car_rw.sim_world(car_rw.RealWorldConfig(H=20, sim_model=str(path)))
    assert world.world == plus and world.task == default.task    # same task, same target
    # a file without noise or perturbation gives a deterministic world
    bare = save_model(tmp_path / "bare.json", _lab_like_model())
    world = car_rw.sim_world(car_rw.RealWorldConfig(H=20, sim_model=str(bare)))
    assert world.world == NoisyModel(_lab_like_model())


def test_run_key_hashes_the_model_file_and_leaves_it_out_when_none(tmp_path):
    cfg = car_rw.RealWorldConfig(H=20)
    key = car_rw._key(3, cfg)
    assert "sim_model" not in key["cfg"] and key["seed"] == 3    # Σc runs keep their keys
    path = save_model(tmp_path / "plus.json", lab_loop.lab_sigma_c(_lab_like_model()))
    key = car_rw._key(3, car_rw.RealWorldConfig(H=20, sim_model=str(path)))
    assert key["cfg"]["sim_model"] == hashlib.sha256(path.read_bytes()).hexdigest()
    moved = tmp_path / "elsewhere.json"
    moved.write_bytes(path.read_bytes())                         # the content is the key
    assert car_rw._key(3, car_rw.RealWorldConfig(H=20, sim_model=str(moved))) == key


def test_lab_sigma_c_keeps_sigma_c_noise_and_the_perturbation_it_can_apply():
    plus = lab_loop.lab_sigma_c(_lab_like_model())
    assert dict(plus.process_noise) == dict(SIGMA_C_PROCESS_NOISE)
    assert not plus.perturbation                                   # as the figures' Σc: none
    plus = lab_loop.lab_sigma_c(_lab_like_model(), perturbation_scale=1.0)
    assert dict(plus.perturbation) == dict(SIGMA_C_PERTURBATION)   # all of Σc's names exist
    half = lab_loop.lab_sigma_c(_lab_like_model(), perturbation_scale=0.5)
    assert dict(half.perturbation) == pytest.approx({k: 0.5 * v for k, v in SIGMA_C_PERTURBATION.items()})
    bare = lab_loop.lab_sigma_c(Model(), perturbation_scale=1.0)          # no servo lag, no motor curve
    assert "servo_lag.tau" not in bare.perturbation and "mass" in bare.perturbation
    assert "delta" not in bare.process_noise and bare.process_noise["vx"] == SIGMA_C_PROCESS_NOISE["vx"]


def test_identification_logs_are_whole_logs_and_counted():
    logs = lab_loop.identification_logs(None, seed=1, train_mixes=("standard",), heldout_mixes=("gentle",),
                                        duration_s=2.0)
    assert len(logs.train) == 1 and len(logs.heldout) == 1 and logs.mixes == ("standard", "gentle")
    assert logs.seconds == pytest.approx(4.0)
    assert {"vx", "vy", "r", "omega", "delta_cmd", "throttle_cmd"} <= set(logs.train[0].columns)
    again = lab_loop.identification_logs(None, seed=1, train_mixes=("standard",), heldout_mixes=("gentle",),
                                         duration_s=2.0)
    assert again.train[0].equals(logs.train[0])                  # a function of the seed
    with pytest.raises(ValueError, match="held-out"):
        lab_loop.identification_logs(None, heldout_mixes=())


def test_comparison_table_counts_identification_seconds_for_the_lab_model_only():
    ep = lambda c, n: type("E", (), {"total_cost": c, "x": np.zeros((n + 1, 4))})()
    run = lambda costs: car_rw.RealWorldRun(
        method="algorithm1", seed=0, episodes=tuple(ep(c, 60) for c in costs), sim_policy=None,
        final_policy=None, sim_eval=(ep(50, 60), ep(40, 60)), final_eval=(ep(30, 60),),
        info={"replans": 1, "converged": True})
    table = lab_loop.comparison_table([run([50, 30])], [run([30, 20])], threshold=35.0,
                                      identification_seconds=120.0)
    before, after = table.iloc[0], table.iloc[1]
    assert before["seconds to reach"] == pytest.approx(6.0) and after["seconds to reach"] == pytest.approx(3.0)
    assert before["seconds to reach incl. identification"] == pytest.approx(6.0)
    assert after["seconds to reach incl. identification"] == pytest.approx(123.0)
    assert before["Σc policy on Σrw"] == pytest.approx(45.0) and after["final policy on Σrw"] == 30.0
