"""The relighting experiment (harness/experiments/relighting.py, issue 13): its held-out set, its rows, its
claims and its report section. Tiny settings: R = 4, 24 x 24 pixels, families of 3-5 rotations."""
from __future__ import annotations

import csv
import os

import numpy as np
import pytest

from harness.experiments import relighting as rl
from harness.experiments.config import ReproduceConfig
from harness.experiments.run import SceneRun
from prt.errors import InputError
from prt.scene.model import default_scene


#: the environment's share of the default families' priors is 0.1 up to float64 rounding of their sums
PRIOR_SHARE_RTOL = 1e-12


def _cfg(tmp_path, **kw):
    return ReproduceConfig(quick=True, R=4, width=24, spp=4, cache_dir=os.fspath(tmp_path), **kw).resolved()


def _tests_by_kind(scene, families, fam):
    return {k: [t for t in rl.lighting_set(scene, families) if rl.held_out_kind(t, fam) == k] for k in rl.HELD_OUT}


def test_held_out_set_is_disjoint_from_the_family():
    """Every in-between rotation is half-way between two members (so no member), inside the window; the
    outside rotations lie beyond it; the own lighting is rotation 0; no rotation appears twice."""
    scene = default_scene(grid_vertices=3, width=8, height=8)
    fams = rl.parse_families("45:19,180:72")
    tests = rl.lighting_set(scene, fams)
    rots = [t.rotation_deg for t in tests if not t.alternate]
    assert len(rots) == len({round(r, 6) for r in rots})
    for fam in fams:
        members = np.asarray(fam.angles(), np.float64)
        step = float(np.diff(np.sort(members)).min())
        by = _tests_by_kind(scene, fams, fam)
        # the family's own in-between rotations are never members (only a fixed outside angle can be one:
        # 180 is an end of a 360-degree family); other families' are "other" inside the window
        assert all(t.rotation_deg in rl.OUTSIDE_ANGLES_DEG for t in by["member"])
        assert all(not rl.is_member(fam, m) for m in rl._between(fam)) and len(by["inside"]) == len(rl._between(fam))
        for t in by["inside"]:
            assert np.abs(members - t.rotation_deg).min() >= step / 2 - 1e-9  # half-way: a full half step off
            assert abs(t.rotation_deg) <= fam.window_deg
        for t in by["outside"]:
            assert abs(t.rotation_deg) > fam.window_deg
        assert [t.rotation_deg for t in by["own"]] == [0.0]
    narrow = _tests_by_kind(scene, fams, fams[0])
    assert not narrow["member"]
    # the +-45 / 19 family: its 18 midpoints (5 degrees apart) inside, the six outside angles outside
    mids = sorted(t.rotation_deg for t in narrow["inside"])
    assert np.allclose(mids, np.arange(-42.5, 45.0, 5.0))
    assert set(rl.OUTSIDE_ANGLES_DEG) <= {t.rotation_deg for t in narrow["outside"]}  # + the wide family's


def test_default_families_hold_out_each_others_tests():
    """The default families (ReproduceConfig.families: one window sampled every 5 and every 1 degree) each
    keep every in-between rotation of the other away from their members, half a step of their own off or more
    (the finer family subdivides each of the coarser one's intervals into an odd count, 5, so the coarser
    one's midpoints are the finer one's too), and keep the environment's share of the prior alike."""
    fams = rl.parse_families(ReproduceConfig().families)
    assert ReproduceConfig().families == rl.DEFAULT_FAMILIES and len(fams) == 2
    coarse, fine = sorted(fams, key=lambda f: f.rotations)
    assert (coarse.window_deg, fine.window_deg) == (45.0, 45.0)
    fine_step = float(np.diff(fine.angles()).min())
    for a in np.arange(-42.5, 45.0, 5.0):  # the coarse family's 18 midpoints
        assert not rl.is_member(fine, a) and np.abs(fine.angles() - a).min() >= fine_step / 2 - 1e-9
    for a in rl._between(fine):
        assert not rl.is_member(coarse, a)
    for f in fams:  # the environment: 2 of 20 members' worth in both (Family.prior, mean 1)
        p = f.prior(f.n_members())
        assert p[f.own_index()] / p.sum() == pytest.approx(0.1, rel=PRIOR_SHARE_RTOL)


def test_full_turn_in_between_rotations_go_round_the_circle():
    """A full turn's in-between rotations include the one across +-180 and are picked evenly around the
    circle (no two picks closer than the others)."""
    from prt.refine.config import Family

    assert np.allclose(rl._between_all(Family(rotations=3, window_deg=180.0)), [-60.0, 60.0, 180.0])
    mids = rl._between_all(Family(rotations=72, window_deg=180.0))
    assert len(mids) == rl.MAX_BETWEEN_PER_FAMILY
    gaps = np.diff(np.sort(np.append(mids, mids.min() + 360.0)))
    assert gaps.max() - gaps.min() <= 5.0 + 1e-9, gaps  # at most one member step uneven (72 / 18 = 4 steps)


def test_alternates_are_held_out_unless_the_family_includes_them():
    scene = default_scene(grid_vertices=3, width=8, height=8)
    alt = scene.environment.__class__(scene.environment.latlong * 0.5, 10.0, "dimmer")
    scene.extra_environments = [alt]
    plain, with_alt = rl.parse_families("45:19,45:19+alt")
    t = [x for x in rl.lighting_set(scene, [plain]) if x.alternate]
    assert len(t) == 1 and t[0].environment is alt and t[0].rotation_deg is None
    assert rl.held_out_kind(t[0], plain) == "alternate" and rl.held_out_kind(t[0], with_alt) == "member"


@pytest.mark.parametrize("text", ["", "45", "45:x", "45:19:3", "200:19", "45:0", "-5:3", "45:19,45:19", "nan:3",
                                  "45:19@", "45:19@x", "45:19@-1", "45:19@inf", "45:19@2e6", "45:19@0,45:19@0.0"])
def test_bad_families_are_one_line_errors(text):
    with pytest.raises(InputError, match="^--families: "):
        rl.parse_families(text)


def test_families_parse():
    a, b, c = rl.parse_families("45:19, 180:72+alt, alt")
    assert (a.rotations, a.window_deg, a.alternates) == (19, 45.0, False)
    assert (b.rotations, b.window_deg, b.alternates) == (72, 180.0, True)
    assert c.alternates and list(c.angles()) == [0.0]
    assert a.own_weight == 1.0 == c.own_weight
    d, e, f = rl.parse_families("45:19@0, 180:72+alt@2.5, alt@0")
    assert (d.rotations, d.own_weight, d.label()) == (19, 0.0, "±45°/19 own 0")
    assert (e.alternates, e.own_weight) == (True, 2.5) and f.alternates and f.own_weight == 0.0


@pytest.fixture(scope="module")
def tiny_relit(tmp_path_factory):
    """The experiment on the built-in scene at R = 4, 24 x 24, one family of 5 rotations over +-20 degrees
    (no Mitsuba: the experiment needs no reference)."""
    tmp = tmp_path_factory.mktemp("relit")
    run = SceneRun(default_scene(), _cfg(tmp, families="20:5"))
    rows, info = rl.run_relighting(run, ["paper", "lighting"], rl.parse_families("20:5"))
    run.rows.extend(rows)
    run.relighting = info
    return run, info


def test_rows_cover_every_mesh_and_lighting_once(tiny_relit):
    run, info = tiny_relit
    rows = [r for r in run.rows if r["experiment"] == "relighting"]
    assert len(rows) == info["meshes"] * info["lightings"] and info["meshes"] == 4
    assert len({(r["criterion"], r["environment"]) for r in rows}) == len(rows)
    assert {r["held_out"] for r in rows} <= set(rl.HELD_OUT)
    assert all(np.isfinite(r["mesh_rmse"]) and r["mesh_rmse"] > 0 for r in rows)
    print(f"relighting at R=4, 24 px: {info['lightings']} lightings x {info['meshes']} meshes in "
          f"{info['evaluate_s']:.2f} s (refining {info['refine_s']:.2f} s)")


def test_own_lighting_reproduces_fig2_mesh_rmse_exactly(tiny_relit, mitsuba_variant):
    """Rotation 0 under the "own" set is the scene's environment: the same mesh's fig2 row (rendered,
    relit through the pipeline, measured by SceneRun.mesh_error) has the very same mesh_rmse."""
    run, _ = tiny_relit
    n = run.budgets.equal_count
    for method, crit in (("uniform", "-"), ("adaptive", "paper"), ("adaptive", "lighting")):
        fig2 = run.evaluate(run.variant(method, crit, n), "fig2")
        own = next(r for r in run.rows if r["experiment"] == "relighting" and r["criterion"] == crit
                   and r["held_out"] == "own")
        assert own["rotation_deg"] == 0.0 and own["environment"] == run.scene.environment.name
        assert own["mesh_rmse"] == fig2["mesh_rmse"], (crit, own["mesh_rmse"], fig2["mesh_rmse"])


def test_window_claim_agrees_with_the_rows(tiny_relit):
    """"better than uniform under every held-out lighting of its window": yes exactly when no inside row's
    mesh RMSE is at or above uniform's under the same lighting, with that count in the measured value."""
    run, _ = tiny_relit
    claims = rl.window_claims(run)
    rows = [r for r in run.rows if r["experiment"] == "relighting"]
    uni = {r["environment"]: r["mesh_rmse"] for r in rows if r["method"] == "uniform"}
    assert {c["criterion"] for c in claims} == {r["criterion"] for r in rows if r["method"] == "adaptive"}
    for c in claims:
        inside = [r for r in rows if r["criterion"] == c["criterion"] and r["held_out"] == "inside"]
        worse = sum(r["mesh_rmse"] >= uni[r["environment"]] for r in inside)
        assert c["holds"] == ("yes" if worse == 0 else "no")
        assert c["measured_value"].startswith(f"{c['holds']} ({worse} of {len(inside)} worse)")
        t = next(t for t in rl.table(run) if t["criterion"] == c["criterion"])
        assert t["inside_n"] == len(inside)
        ratios = [r["mesh_rmse"] / uni[r["environment"]] for r in inside]
        assert t["inside_mean"] == pytest.approx(np.mean(ratios), rel=1e-12)
        assert t["inside_max"] == pytest.approx(np.max(ratios), rel=1e-12)
        if c["criterion"].startswith("family"):  # the window is the family's, never the split's label
            window = c["measured_value"].rsplit(" rotations of ", 1)[1]
            assert window in info_families(run) and not window.endswith(" edge"), c["measured_value"]


def info_families(run):
    return run.relighting["families"]


def test_report_renders_the_table_the_csv_and_the_plot(tiny_relit, tmp_path):
    from helpers import report_run

    from harness.report.report import write_report

    run, info = tiny_relit
    fake = report_run("relit")
    fake.rows = [dict(r, scene="relit") for r in run.rows if r["experiment"] == "relighting"]
    fake.relighting = info
    html = open(write_report(tmp_path, [fake], [], {"date": "d", "commit": "c", "seconds": 1.0, "versions": {},
                                                   "variant": "scalar_rgb", "machine": "m", "python": "3",
                                                   "config": {}})).read()
    assert "Relighting: meshes under lightings they were not refined for" in html
    assert (tmp_path / "relit" / "plot_relighting_mesh_rmse_vs_rotation.png").stat().st_size > 1000
    with open(tmp_path / "relighting.csv") as f:
        table = list(csv.DictReader(f))
    assert {t["criterion"] for t in table} == {r["criterion"] for r in fake.rows if r["method"] == "adaptive"}
    for t in table:
        assert f"<td class=\"l\">{t['criterion']}</td>" in html
    claims = open(tmp_path / "claims.csv").read()
    assert "better than uniform under every held-out lighting of its window" in claims


def test_reproduce_paper_checks_families_before_any_work():
    from harness.cli.reproduce import check_config

    check_config(ReproduceConfig(families="45:19,180:72+alt,alt"))
    with pytest.raises(InputError, match="^--families: expected WINDOW:COUNT"):
        check_config(ReproduceConfig(families="45"))
    with pytest.raises(InputError, match="^--splits: expected red_green, edge or edge_flip, got 'bisect'"):
        check_config(ReproduceConfig(splits="red_green,bisect"))
    check_config(ReproduceConfig(alpha=1.0))  # the edge meshes are made with alpha 0 (family_meshes)
