"""The README verdict is generated from claims.csv and metrics.csv (issue 12, finding 7): every number in
it comes from the files, and it changes when they do."""
import csv
import json
import subprocess
import sys

import pytest

from harness.report import verdict as V
from prt.errors import InputError
from tests.helpers import REPO

CLAIM_COLUMNS = ["scene", "claim", "criterion", "region", "judged_by", "paper_value", "measured_value",
                 "decided_by", "holds", "at_least_paper", "matches_paper"]
FIG2 = "adaptive better than uniform at 1,681 vertices"
EQ = "equal quality with about 20 % of the vertices"


def _claims():
    return [
        dict(scene="alpha", claim=FIG2, criterion="paper", region="near", judged_by="mesh error",
             paper_value="smoother", measured_value="mesh RMSE 0.0781 vs 0.1452", decided_by="mesh_rmse",
             holds="yes", at_least_paper="-", matches_paper="-"),
        dict(scene="alpha", claim=FIG2, criterion="paper", region="far", judged_by="mesh error",
             paper_value="smoother", measured_value="mesh RMSE 0.1423 vs 0.1141", decided_by="mesh_rmse",
             holds="no", at_least_paper="-", matches_paper="-"),
        dict(scene="alpha", claim=EQ, criterion="lighting", region="whole", judged_by="mesh error",
             paper_value="2,154 / 10,201 = 21.1 %", measured_value="1298 / 10201 vertices = 12.7 %",
             decided_by="mesh_ssim", holds="yes", at_least_paper="yes", matches_paper="no"),
        dict(scene="beta", claim=EQ, criterion="lighting", region="whole", judged_by="vs Mitsuba",
             paper_value="2,154 / 10,201 = 21.1 %", measured_value="both meshes within noise of the floor 0.0893",
             decided_by="floor", holds="at floor", at_least_paper="-", matches_paper="-"),
        dict(scene="beta", claim=FIG2, criterion="paper", region="near", judged_by="vs Mitsuba",
             paper_value="smoother", measured_value="reference noise 9.94 > 0.05", decided_by="reference noise",
             holds="reference not converged", at_least_paper="-", matches_paper="-"),
    ]


def _metrics():
    base = dict(experiment="fig2", method="uniform", criterion="-", reference_spp="512")
    return [dict(base, scene="alpha", reference_rel_noise="0.0188", reference_converged="yes"),
            dict(base, scene="beta", reference_rel_noise="9.94", reference_converged="no")]


def _write(d, claims, metrics, seconds=372.0):
    d.mkdir(parents=True, exist_ok=True)
    with open(d / "claims.csv", "w", newline="") as f:
        w = csv.DictWriter(f, CLAIM_COLUMNS)
        w.writeheader()
        w.writerows(claims)
    cols = list(metrics[0])
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, cols)
        w.writeheader()
        w.writerows(metrics)
    (d / "run.json").write_text(json.dumps({"date": "2027-01-02 03:04", "commit": "abc1234", "seconds": seconds,
                                            "machine": "x86_64, 2 cores, Linux", "cores": 2}))
    return d


def test_verdict_counts_and_values_come_from_the_csvs(tmp_path):
    text = V.verdict_from_dir(_write(tmp_path / "r", _claims(), _metrics()), "reports/x")
    # counts of each verdict
    assert "Of the 5 claim rows of this run (2 scenes: alpha and beta; criteria `paper` and `lighting`)" in text
    assert "2 hold, 1 do not hold, 1 are at PRT's floor and 1 have a reference that did not converge" in text
    assert "`paper`: 1 of 3 rows hold" in text and "`lighting`: 1 of 2 rows hold" in text
    # measured values of the rows that hold, quoted from claims.csv
    assert "mesh RMSE 0.0781 vs 0.1452" in text and "1298 / 10201 vertices = 12.7 %" in text
    assert "At least as good as the paper's figure in 1 of 1 rows" in text
    # the references from metrics.csv
    assert "512 spp" in text and "1.88 % (alpha)" in text and "994 % (beta)" in text
    assert "not converged on beta" in text
    # the run line, and every row in the table
    assert "Full default run of 2027-01-02 03:04 UTC, commit `abc1234`, 6.2 min on 2 cores" in text
    assert "[claims.csv](reports/x/claims.csv)" in text
    assert text.count("\n| alpha |") == 3 and text.count("\n| beta |") == 2
    assert "| **reference not converged** |" in text and "| mesh_ssim |" in text


def test_verdict_changes_when_the_csvs_change(tmp_path):
    a = V.verdict_from_dir(_write(tmp_path / "a", _claims(), _metrics()))
    claims = _claims()
    claims[1] = dict(claims[1], holds="yes", measured_value="mesh RMSE 0.1011 vs 0.1141")
    metrics = _metrics()
    metrics[0] = dict(metrics[0], reference_rel_noise="0.0231")
    b = V.verdict_from_dir(_write(tmp_path / "b", claims, metrics, seconds=600.0))
    assert a != b
    assert "3 hold, 0 do not hold" in b and "`paper`: 2 of 3 rows hold" in b
    assert "mesh RMSE 0.1011 vs 0.1141" in b and "mesh RMSE 0.1011" not in a
    assert "2.31 % (alpha)" in b and "10.0 min" in b
    # a row removed (an experiment dropped) leaves the table and the counts
    c = V.verdict_from_dir(_write(tmp_path / "c", claims[:-1], metrics))
    assert "Of the 4 claim rows" in c and "reference not converged" not in c.split("| scene |")[1]


def test_splice_replaces_only_between_the_markers():
    readme = f"# T\n\nbefore\n{V.BEGIN}\nold verdict 0.0951\n{V.END}\nafter\n"
    out = V.splice(readme, "new section")
    assert out == f"# T\n\nbefore\n{V.BEGIN}\nnew section\n{V.END}\nafter\n"
    assert V.splice(out, "new section") == out  # idempotent
    for bad in ("no markers", f"{V.END}\n{V.BEGIN}", f"{V.BEGIN}\n{V.BEGIN}\n{V.END}"):
        with pytest.raises(InputError, match="verdict:begin"):
            V.splice(bad, "x")


def test_script_writes_the_readme_and_the_repository_readme_has_the_markers(tmp_path):
    d = _write(tmp_path / "r", _claims(), _metrics())
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n\n{V.BEGIN}\nstale\n{V.END}\n\ntail\n")
    p = subprocess.run([sys.executable, "scripts/verdict.py", str(d), "--readme", str(readme)], cwd=REPO,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    text = readme.read_text()
    assert "stale" not in text and "Of the 5 claim rows" in text and text.endswith(f"{V.END}\n\ntail\n")
    real = (REPO / "README.md").read_text()
    assert real.count(V.BEGIN) == 1 and real.count(V.END) == 1 and real.index(V.BEGIN) < real.index(V.END)


def test_slack_reads_the_judging_window():
    """"Matches the paper's figure" means within [1 - s, 1 + s] x the paper's ratio
    (CLAIM_RATIO_SLACK = s): the verdict says +-25 % for s = 0.25 (it printed "+--75 %")."""
    from harness.experiments.claims import CLAIM_RATIO_SLACK
    from harness.report.verdict import _slack

    assert _slack() == f"+-{100 * CLAIM_RATIO_SLACK:.3g} %"
    if CLAIM_RATIO_SLACK == 0.25:
        assert _slack() == "+-25 %"
