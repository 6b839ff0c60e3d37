# ---
# jupyter:
#   jupytext:
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # Does a drifting car counter-steer? The DART car's real drift logs
#
# **What the paper says.** Of its learned drift (Fig 6): "The car is able to quickly initiate a
# drifting motion by turning into the drift, briefly counter steering, and then settling on a
# near constant steering angle"; of the policy learned on its real car (Fig 8), "a longer period
# of counter-steering". The paper does not say how its car is driven; the classic counter-steered
# drift is a rear-driven car's (Σs's rear-drive variant in `table_equilibria`).
#
# **What this notebook measures.** The two steady power-on drift runs of the DART JetRacer
# (`81_drifting_tapes_and_tiles`, registry `data/registry.csv`; **real** measurements, a 4WD car
# of another kind than the paper's): of the samples turning faster than `r_min` rad/s, the share
# steering into the turn, counter-steering and near zero (`drift.studies.car_metrics.
# steering_sides`), with the yaw rate from the motion-capture pose and from the IMU. Σs's own 4WD
# drift is open-loop stable with the steering into the turn (`table_equilibria`, Fig 5 notebook);
# its rear-drive variant has the counter-steered drift. The counter-steer claims of Figs 6 and 8
# give this as their reason.

# %% tags=["parameters"]
figures_dir = "../figures"
r_min = 1.5
threshold = 0.05

# %%
import pandas as pd

from drift.plotting import save_snippet, save_table
from drift.realworld.calibrate import default_split, load_logs
from drift.studies.car_metrics import steering_sides

train, validation = default_split()
drift_runs = [p for p in train + validation if "/81_drifting_tapes_and_tiles/" in p]
assert len(drift_runs) == 2, "the registry's two DART drift runs"
rows = []
for path, log in load_logs(drift_runs).items():
    for source, column in (("pose", "r"), ("IMU", "r_imu")):
        rows.append({"log": path.rsplit("/", 1)[-1], "yaw rate from": source,
                     **steering_sides(log["delta_cmd"], log[column], r_min=r_min,
                                      threshold=threshold)})
sides = pd.DataFrame(rows)
save_table(sides, figures_dir, "table_dart_steering_sides", floatfmt=".3g")
sides

# %%
pose = sides[sides["yaw rate from"] == "pose"]
text = (f"Of the samples turning faster than {r_min:g} rad/s in the DART car's two drift runs "
        f"({', '.join(str(n) for n in pose['samples'])} samples), "
        f"{', '.join(f'{v:.0%}' for v in pose['into'])} steer into the turn and "
        f"{', '.join(f'{v:.0%}' for v in pose['counter'])} counter-steer (steering beyond "
        f"{threshold:.0%} of full lock; yaw rate from the pose, the IMU's gives "
        f"{', '.join(f'{v:.0%}' for v in sides[sides['yaw rate from'] == 'IMU']['into'])} into the "
        "turn). ")
if (pose["into"] > 0.9).all():
    text += ("The paper's counter-steer is not what this 4WD car does: like Σs's 4WD drift "
             "(open-loop stable with the steering into the turn, `table_equilibria.md`), it holds "
             "its drift steering into the turn; the counter-steered drift is the rear-drive "
             "variant's.")
elif (pose["counter"] > 0.5).any():
    text += "This car counter-steers in its drift, as the paper's does."
else:
    text += "This car steers neither way consistently in its drift."
save_snippet(text, figures_dir, "dart_steering")
print(text)
# a bug, not a finding, if it fails: each drift run turns fast for seconds (20 Hz rows)
assert (sides["samples"] >= 100).all(), "a DART drift run with under 5 s of fast turning"
