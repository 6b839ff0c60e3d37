"""Small simulated tidy logs shared by the lab's unit tests."""

from __future__ import annotations

import numpy as np
import pandas as pd

from drift.lab.predict import STATES
from drift.vehicle import Stepper, simulate


def simulated_log(model, T, rng, episode=0, noise=None, *, hold=20, steer_max=0.9,
                  throttle=(0.1, 0.7)):
    """Tidy episode of ``T`` rows simulated by ``model`` under random commands held for ``hold``
    steps (steering in ``±steer_max``, throttle in ``throttle``), from 1 m/s straight; ``noise``
    (state -> std) is added to the states when given."""
    n = -(-T // hold)
    steer = np.repeat(rng.uniform(-steer_max, steer_max, n), hold)[:T]
    thr = np.repeat(rng.uniform(*throttle, n), hold)[:T]
    tr = simulate(model, {"vx": 1.0, "vy": 0.0, "r": 0.0, "omega": 1.0 / 0.0233},
                  np.c_[steer, thr], engine=Stepper(model), u_before=(steer[0], thr[0]))
    df = pd.DataFrame({"t": tr.time[:-1], "episode": episode, "delta_cmd": steer,
                       "throttle_cmd": thr})
    for s in STATES:
        df[s] = getattr(tr, s)[:-1]
        if noise:
            df[s] += noise[s] * rng.standard_normal(T)
    return df
