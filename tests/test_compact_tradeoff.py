"""The sparsification x format trade-off (harness/compact_tradeoff.py) on a tiny scene, and the README
table generated from its CSV."""
import numpy as np
import pytest

from harness import compact_tradeoff as ct
from prt.errors import InputError
from prt.scene.model import default_scene


@pytest.fixture(scope="module")
def rows():
    return ct.scene_rows("tiny", default_scene(9), 8, progress=False)


def test_rows_cover_thresholds_and_formats(rows):
    assert len(rows) == 2 * len(ct.THRESHOLDS) + (len(ct.RULES) - 1) * len(ct.WEIGHTED_THRESHOLDS)
    by = {(r["storage"], r["rel_threshold"]): r for r in rows if r["rule"] == "magnitude"}
    assert float(by[("float32", ct.THRESHOLDS[0])]["added_rel_rmse"]) == 0.0  # the reference itself
    for thr in ct.THRESHOLDS:
        a, b = by[("float32", thr)], by[("float16", thr)]
        assert a["nnz_per_vertex"] == b["nnz_per_vertex"]  # the format keeps the sparsity
        assert float(b["kb_per_vertex"]) < 0.55 * float(a["kb_per_vertex"])
    assert 0 < float(by[("float16", ct.THRESHOLDS[0])]["added_rel_rmse"]) < ct.ERROR_FLOOR  # the format alone
    nnz = [float(by[("float32", t)]["nnz_per_vertex"]) for t in ct.THRESHOLDS]
    assert nnz == sorted(nnz, reverse=True) and nnz[-1] < nnz[0]  # coarser thresholds keep fewer
    assert float(by[("float32", ct.THRESHOLDS[0])]["heldout_rel_rmse"]) == 0.0  # the reference under every lighting
    for rule in ct.RULES[1:]:  # weighted rules: float16 only, subsets of the stored rows, coarser keeps fewer
        rr = [r for r in rows if r["rule"] == rule]
        assert [float(r["rel_threshold"]) for r in rr] == list(ct.WEIGHTED_THRESHOLDS)
        assert {r["storage"] for r in rr} == {"float16"}
        w = [float(r["nnz_per_vertex"]) for r in rr]
        assert w == sorted(w, reverse=True) and w[0] <= nnz[0]
        assert all(float(r["heldout_rel_rmse"]) >= 0 for r in rr)


def test_weighted_resparsify_rules():
    """Weights of one keep what the precompute's rule keeps; a weight of zero drops a coefficient; scores rank by
    ``|c| w``: with weights 1 and 10 for two coefficients of one row, the threshold between their scores keeps
    the weighted one even where it is the smaller."""
    import scipy.sparse as sp

    from harness.experiments.datasize import resparsify

    rng = np.random.default_rng(4)
    m = sp.random(200, 64, density=0.5, format="csr", random_state=5, dtype=np.float32)
    m.data = (rng.normal(size=m.nnz) * np.exp(3 * rng.normal(size=m.nnz))).astype(np.float32)
    for thr in (1e-4, 1e-2, 0.3):
        a, b = resparsify(m, thr), resparsify(m, thr, weights=np.ones(64))
        assert (a != b).nnz == 0 and a.nnz == b.nnz
    w = np.ones(64)
    w[::2] = 0.0
    z = resparsify(m, 1e-9, weights=w)
    assert z.nnz > 0 and not np.any(z.tocoo().col % 2 == 0)  # zero weight: dropped
    two = sp.csr_matrix(np.array([[1.0, 0.5]], np.float32))
    kept = resparsify(two, 0.9, weights=np.array([1.0, 10.0]))  # scores 1 and 5: only the second passes 0.9 x 5
    assert kept.toarray().tolist() == [[0.0, 0.5]]
    with pytest.raises(ValueError, match="weights"):
        resparsify(two, 0.1, weights=np.array([1.0, -1.0]))
    np.testing.assert_allclose(ct.rule_weights("family", 8, [np.ones((384, 3)), -2 * np.ones((384, 3))]),
                               np.sqrt(2.5) * np.ones(384))  # RMS over the family of |L| in luminance
    assert ct.rule_weights("magnitude", 8, []) is None


def test_readme_table_is_generated_from_the_csv(rows, tmp_path):
    ct.write_csv(rows, tmp_path / "t.csv")
    back = ct.read_csv(tmp_path / "t.csv")
    table = ct.readme_table(back)
    assert table == ct.readme_table(rows)
    lines = [ln for ln in table.splitlines() if ln.startswith("| tiny |")]
    assert len(lines) == 2 + len(ct.RULES) - 1 and lines[1].split("|")[3].strip() == "float16"
    assert [ln.split("|")[4].strip() for ln in lines] == ["magnitude", "magnitude", *ct.RULES[1:]]
    last = table.splitlines()[-1]  # generated: the rule with the fewest held-out bytes within the floor, or none
    assert last.startswith("Fewest float16 bytes within the floor under the held-out rotations, by rule: tiny ")
    assert last.split("tiny ")[1].split(" ")[0].rstrip(".") in (*ct.RULES, "none")
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{ct.BEGIN}\nSTALE TABLE\n{ct.END}\nrest\n")
    ct.write_readme(readme, back)
    text = readme.read_text()
    assert "STALE" not in text and table in text and text.startswith("intro\n") and text.endswith("rest\n")
    ct.plot(back, tmp_path / "t.png")
    assert (tmp_path / "t.png").stat().st_size > 0
    bare = tmp_path / "bare.md"
    bare.write_text("no block\n")
    with pytest.raises(InputError, match="bare.md: no <!-- compact:begin -->"):
        ct.write_readme(bare, back)
