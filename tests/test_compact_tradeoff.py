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
    assert len(rows) == 2 * len(ct.THRESHOLDS)
    by = {(r["storage"], r["rel_threshold"]): r for r in rows}
    assert float(by[("float32", ct.THRESHOLDS[0])]["added_rel_rmse"]) == 0.0  # the reference itself
    for thr in ct.THRESHOLDS:
        a, b = by[("float32", thr)], by[("float16", thr)]
        assert a["nnz_per_vertex"] == b["nnz_per_vertex"]  # the format keeps the sparsity
        assert float(b["kb_per_vertex"]) < 0.55 * float(a["kb_per_vertex"])
    assert 0 < float(by[("float16", ct.THRESHOLDS[0])]["added_rel_rmse"]) < ct.ERROR_FLOOR  # the format alone
    nnz = [float(by[("float32", t)]["nnz_per_vertex"]) for t in ct.THRESHOLDS]
    assert nnz == sorted(nnz, reverse=True) and nnz[-1] < nnz[0]  # coarser thresholds keep fewer


def test_readme_table_is_generated_from_the_csv(rows, tmp_path):
    ct.write_csv(rows, tmp_path / "t.csv")
    back = ct.read_csv(tmp_path / "t.csv")
    table = ct.readme_table(back)
    assert table == ct.readme_table(rows)
    lines = [ln for ln in table.splitlines() if ln.startswith("| tiny |")]
    assert len(lines) == 2 and lines[1].split("|")[3].strip() == "float16"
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
