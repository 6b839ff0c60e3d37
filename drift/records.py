"""Plain-data forms of the library's objects, for the result store (:mod:`drift.cache`).

Each ``*_data(obj)`` returns a data tree (dicts, lists, scalars, arrays: what
:func:`drift.cache.to_tree` accepts) holding exactly the constructor arguments of ``obj``; the
matching ``*_from(tree)`` calls the constructor again, so derived quantities (a GP's Cholesky
factors, an RBF policy's posterior) are recomputed from the stored ones, the same bits from the
same inputs. A tree names its kind (``"kind"``) where one slot can hold several classes.

=====================  =========================================================================
object                 tree
=====================  =========================================================================
RBFPolicy              ``{kind: "rbf", inputs, targets, hyp, max_u, squash}``
LinearPolicy           ``{kind: "linear", A, b, max_u, squash}``
GPModel                ``{X, Y, log_hyp, prior_mean: GPModel tree or null}``
1-D Episode            ``{kind: "oned", x, u, cost}``
car Episode            ``{kind: "car", x, u, cost, traj: trajectory, frame or null}``
Trajectory             ``{kind: "trajectory", time, names, states, commands, dt}``
DataFrame              ``{kind: "frame", columns, values: {column: array}, attrs}``
PilcoRun               ``{episodes, iterations: [{policy, predicted_J, model, episode,
                       optimizer_status}], policy, model}``
=====================  =========================================================================
"""

from __future__ import annotations

import numpy as np
import pandas as pd


def policy_data(policy) -> dict | None:
    """An RBF or linear policy (or None) as data."""
    from drift.mm.policy import LinearPolicy, RBFPolicy

    if policy is None:
        return None
    if isinstance(policy, RBFPolicy):
        return {"kind": "rbf", "inputs": policy.inputs, "targets": policy.targets,
                "hyp": policy.hyp, "max_u": policy.max_u, "squash": policy.squash}
    if isinstance(policy, LinearPolicy):
        return {"kind": "linear", "A": policy.A, "b": policy.b, "max_u": policy.max_u,
                "squash": policy.squash}
    raise TypeError(f"no data form for a policy of type {type(policy).__name__}")


def policy_from(tree: dict | None):
    from drift.mm.policy import LinearPolicy, RBFPolicy

    if tree is None:
        return None
    kind = tree["kind"]
    if kind == "rbf":
        return RBFPolicy(tree["inputs"], tree["targets"], tree["hyp"], tree["max_u"], tree["squash"])
    if kind == "linear":
        return LinearPolicy(tree["A"], tree["b"], tree["max_u"], tree["squash"])
    raise ValueError(f"unknown policy kind {kind!r}")


def gp_data(model) -> dict | None:
    """A :class:`drift.gp.GPModel` (or None) as data; its prior mean must be a GPModel or None."""
    from drift.gp.regression import GPModel

    if model is None:
        return None
    if not isinstance(model, GPModel):
        raise TypeError(f"no data form for a model of type {type(model).__name__}")
    if model.prior_mean is not None and not isinstance(model.prior_mean, GPModel):
        raise TypeError(f"no data form for a prior mean of type {type(model.prior_mean).__name__}")
    return {"X": model.X, "Y": model.Y, "log_hyp": model.log_hyp,
            "prior_mean": gp_data(model.prior_mean)}


def gp_from(tree: dict | None):
    from drift.gp.regression import GPModel

    if tree is None:
        return None
    return GPModel(tree["X"], tree["Y"], tree["log_hyp"], gp_from(tree["prior_mean"]))


def frame_data(df: pd.DataFrame) -> dict:
    """A data frame with a default (range) index: its columns as arrays, its ``attrs`` as data."""
    if not isinstance(df.index, pd.RangeIndex) or df.index.start != 0 or df.index.step != 1:
        raise TypeError("no data form for a frame whose index is not 0, 1, 2, ...")
    values = {}
    for c in df.columns:
        col = df[c].to_numpy()
        if col.dtype == object:
            if not all(isinstance(v, str) for v in col):
                raise TypeError(f"no data form for column {c!r} of mixed objects")
            col = col.astype(str)
        values[str(c)] = col
    return {"kind": "frame", "columns": [str(c) for c in df.columns], "values": values,
            "attrs": dict(df.attrs)}


def frame_from(tree: dict) -> pd.DataFrame:
    df = pd.DataFrame({c: tree["values"][c] for c in tree["columns"]},
                      columns=tree["columns"])
    for c in df.columns:
        if df[c].dtype.kind == "U":
            df[c] = df[c].astype(object)
    df.attrs.update(tree["attrs"])
    return df


def trajectory_data(traj) -> dict | None:
    """A car episode's ``traj``: a simulator :class:`~drift.vehicle.simulate.Trajectory`, a data
    frame (a live-car episode's converted log) or None."""
    from drift.vehicle.simulate import Trajectory

    if traj is None:
        return None
    if isinstance(traj, Trajectory):
        return {"kind": "trajectory", "time": traj.time, "names": list(traj.names),
                "states": traj.states, "commands": traj.commands, "dt": float(traj.dt)}
    if isinstance(traj, pd.DataFrame):
        return frame_data(traj)
    raise TypeError(f"no data form for a trajectory of type {type(traj).__name__}")


def trajectory_from(tree: dict | None):
    from drift.vehicle.simulate import Trajectory

    if tree is None:
        return None
    if tree["kind"] == "trajectory":
        return Trajectory(time=tree["time"], names=tuple(tree["names"]), states=tree["states"],
                          commands=tree["commands"], dt=tree["dt"])
    if tree["kind"] == "frame":
        return frame_from(tree)
    raise ValueError(f"unknown trajectory kind {tree['kind']!r}")


def episode_data(ep) -> dict:
    """A 1-D or car episode as data."""
    from drift.domains import car, oned

    if isinstance(ep, oned.Episode):
        return {"kind": "oned", "x": ep.x, "u": ep.u, "cost": ep.cost}
    if isinstance(ep, car.Episode):
        return {"kind": "car", "x": ep.x, "u": ep.u, "cost": ep.cost,
                "traj": trajectory_data(ep.traj)}
    raise TypeError(f"no data form for an episode of type {type(ep).__name__}")


def episode_from(tree: dict):
    from drift.domains import car, oned

    if tree["kind"] == "oned":
        return oned.Episode(tree["x"], tree["u"], tree["cost"])
    if tree["kind"] == "car":
        return car.Episode(tree["x"], tree["u"], tree["cost"], trajectory_from(tree["traj"]))
    raise ValueError(f"unknown episode kind {tree['kind']!r}")


def episodes_data(episodes) -> list:
    return [episode_data(e) for e in episodes]


def episodes_from(trees) -> tuple:
    return tuple(episode_from(t) for t in trees)


def pilco_run_data(run) -> dict:
    """A :class:`drift.pilco.PilcoRun` as data (its iterations' models and episodes included)."""
    def iteration(it):
        d = {"policy": policy_data(it.policy), "predicted_J": float(it.predicted_J),
             "model": gp_data(it.model), "episode": episode_data(it.episode),
             "optimizer_status": str(it.optimizer_status)}
        if it.more_episodes:            # left out when empty: older records stay as they were
            d["more_episodes"] = episodes_data(it.more_episodes)
        return d

    return {"episodes": episodes_data(run.episodes),
            "iterations": [iteration(it) for it in run.iterations],
            "policy": policy_data(run.policy), "model": gp_data(run.model)}


def pilco_run_from(tree: dict):
    from drift.pilco import Iteration, PilcoRun

    iterations = tuple(Iteration(policy=policy_from(it["policy"]), predicted_J=it["predicted_J"],
                                 model=gp_from(it["model"]), episode=episode_from(it["episode"]),
                                 optimizer_status=it["optimizer_status"],
                                 more_episodes=episodes_from(it.get("more_episodes", ())))
                       for it in tree["iterations"])
    return PilcoRun(episodes=episodes_from(tree["episodes"]), iterations=iterations,
                    policy=policy_from(tree["policy"]), model=gp_from(tree["model"]))


def plain(value):
    """Nested tuples, lists, dicts and NumPy scalars of an ``info`` dict as lists, dicts and
    Python numbers (what the store keeps of them)."""
    if isinstance(value, (list, tuple)):
        return [plain(v) for v in value]
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, np.generic):
        return value.item()
    return value
