"""Which candidate helps where, and where the residual is (issue 27, "scoring by region").

Every round of ``drift diagnose`` scores each hypothesis again on the held-out rows of each driving
region (forward, braking, reverse, still, all: :func:`drift.lab.regions.candidates_by_region`),
as the ranking scored them over all rows; the report shows it per round and names the driving
region where the final model's residual is largest. On the simulated second car whose speed
controller brakes and reverses, ``brake_reverse`` helps in braking and reverse driving, not
forward, and the model without it has its residual named there.
"""

import numpy as np
import pandas as pd
import pytest

from drift.lab.diagnose import (Options, diagnose, residual_region, where_residual,
                                write_outputs)
from drift.lab.rank import NONE_OF_THE_ABOVE, REFERENCE
from drift.lab.regions import LabDataError, drop_by_region
from drift.logs import convert
from drift.simcar.second_car import drive, nominal_model, record

#: the motor force stays the car's (only the rear grip is re-fitted), so that the brake's help
#: stays where the brake acts: with the motor force re-fitted, the missing brake pulls it from
#: 30 N to 22 N and the brake's largest drop is in forward driving (docs/lab.md).
QUICK = dict(fit_params=("tire_d_rear",), misset=False, horizon=5, n_starts=1, max_nfev=8,
             stride=10, n_boot=50, store=None)


@pytest.fixture(scope="module")
def result():
    """Three 20 s runs of the second car whose speed controller brakes and reverses (the driver
    brakes and rests at neutral before reversing), diagnosed from its nominal model with the
    latency and the brake as candidates, the last run held out."""
    truth = nominal_model().with_effect("brake_reverse", brake_ratio=1.5)
    logs = []
    for i in range(3):
        rng = np.random.default_rng(70 + i)
        traj = drive(truth, rng, duration_s=20.0, reverse_fraction=0.3, brake_stops=True)
        logs.append((f"run_{i}.csv", convert(record(traj, rng)).data))
    return diagnose(logs, nominal_model(), ["run_2.csv"],
                    Options(candidates=["latency", "brake_reverse"], **QUICK), label="my car")


def test_the_brake_helps_in_braking_and_reverse_driving_not_forward(result):
    (table,) = result.regions
    ranking = result.rankings[0]
    assert ranking.adopted == "brake_reverse", ranking.verdict
    t = table.set_index(["effect", "region"])
    # the region "all" is the ranking's own score, the rows scored again from the fitted models
    for name, e in ranking.errors.items():
        assert t.loc[(name, "all"), "heldout_error"] == pytest.approx(e, rel=1e-9), name
    assert set(table["region"]) >= {"forward", "braking", "reverse", "all"}
    drop = t["error_drop"].xs("brake_reverse")
    best = max(("braking", "reverse"), key=lambda r: drop[r])
    assert drop[best] > drop["forward"] + 0.3 and drop["forward"] < 0.1, drop
    assert t.loc[("brake_reverse", best), "drop_lower95"] > 0
    assert abs(t["error_drop"].xs("latency")).max() < 0.05          # not hidden: helps nowhere
    assert (t["error_drop"].xs(REFERENCE) == 0).all()
    # the regions partition the rows: their rows and shares of the error add up
    parts = table[(table["effect"] == REFERENCE) & (table["region"] != "all")]
    assert parts["rows"].sum() == t.loc[(REFERENCE, "all"), "rows"]
    assert parts["share"].sum() == pytest.approx(1.0)


def test_without_the_brake_the_residual_is_named_in_braking_or_reverse(result):
    """The re-fit only (the model without the brake) has its residual where the brake acts."""
    (table,) = result.regions
    region, sentence = where_residual(table, result.rankings[0], REFERENCE, "the re-fit only")
    assert region in ("braking", "reverse"), sentence
    e = table.set_index(["effect", "region"])["heldout_error"]
    assert e[(REFERENCE, region)] > 1.5 * e[(REFERENCE, "forward")]
    assert sentence.startswith(f"Where the residual is: the held-out error of the re-fit only "
                               f"is largest in {region} driving")
    # the residual model corrects the brake's fit, not the re-fit: no pointer of its own here
    assert NONE_OF_THE_ABOVE not in sentence


def test_docs_lab_states_these_drops_and_errors(result):
    """docs/lab.md quotes this case's numbers: they are the table's."""
    import re
    from pathlib import Path

    (table,) = result.regions
    t = table.set_index(["effect", "region"])
    drop, e = t["error_drop"].xs("brake_reverse"), t["heldout_error"].xs(REFERENCE)
    expected = (f"`brake_reverse` removes {drop['reverse']:.0%} of the reverse rows' error and "
                f"{drop['forward']:.0%} of the forward rows', and the model without it has its "
                f"residual named in reverse driving (E {e['reverse']:.2f} there against "
                f"{e['forward']:.2f} forward)").replace("%", " %")
    doc = Path(__file__).resolve().parents[1] / "docs" / "lab.md"
    assert expected in re.sub(r"\s+", " ", doc.read_text(encoding="utf-8")), \
        f"docs/lab.md should say: {expected}"


def test_the_report_shows_the_table_per_round_and_regions_csv_has_it(result, tmp_path):
    write_outputs(result, tmp_path, figures=False)
    csv = pd.read_csv(tmp_path / "regions.csv")
    assert list(csv.columns[:3]) == ["round", "effect", "region"]
    assert set(csv["effect"]) >= {REFERENCE, "latency", "brake_reverse"}
    text = (tmp_path / "report.md").read_text()
    section = text.split("Which candidate helps where")[1]
    assert "| brake_reverse" in section and "| reverse (" in section and " rows) " in section
    head = text.split("## Data left out")[0]
    region, sentence = residual_region(result)
    assert region is not None and sentence in head
    assert "the final model (my car + brake_reverse)" in sentence
    assert NONE_OF_THE_ABOVE in sentence                  # it corrects the adopted brake


def test_drop_by_region_against_the_obvious_numbers_and_bad_input():
    rng = np.random.default_rng(0)
    e = rng.uniform(0.5, 2.0, 400)
    regions = {"a": np.arange(400) < 100, "b": np.arange(400) >= 100}
    blocks = np.arange(400) // 20
    t = drop_by_region({"ref": e, "same": e.copy(), "half": e / 4}, "ref", regions, blocks,
                       rng=np.random.default_rng(1), n_boot=100).set_index(["effect", "region"])
    assert t.loc[("ref", "a"), "heldout_error"] == pytest.approx(np.sqrt(e[:100].mean()))
    assert t.loc[("ref", "b"), "rows"] == 300
    assert t.loc[("ref", "a"), "share"] == pytest.approx(e[:100].sum() / e.sum())
    for r in "ab":              # paired resampling: an exact ratio has an interval of zero width
        assert t.loc[("same", r), ["error_drop", "drop_lower95", "drop_upper95"]].tolist() == \
            pytest.approx([0.0, 0.0, 0.0])
        assert t.loc[("half", r), ["error_drop", "drop_lower95", "drop_upper95"]].tolist() == \
            pytest.approx([0.5, 0.5, 0.5])
    with pytest.raises(LabDataError, match=r"'x': shape \(3,\), expected \(400,\)"):
        drop_by_region({"ref": e, "x": e[:3]}, "ref", regions, blocks, rng=rng)
    with pytest.raises(LabDataError, match="reference 'base'"):
        drop_by_region({"ref": e}, "base", regions, blocks, rng=rng)
