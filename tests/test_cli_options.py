"""One meaning per option across subcommands (issue 12): ``--side N`` is a grid side and ``--vertices N``
a vertex count everywhere; ``--alpha`` has one default (RefineConfig.alpha) in every subcommand."""
import numpy as np
import pytest

from harness.cli import build_parser
from harness.cli.scenes import uniform_counts, uniform_level
from prt.errors import InputError
from prt.scene.model import default_scene


def _grid():
    return default_scene(grid_vertices=5, width=8, height=8).objects[0]


def _sphere():
    return default_scene(grid_vertices=5, width=8, height=8).objects[1]  # icosphere: 642 vertices


def test_side_is_a_side_and_vertices_a_count_on_a_grid():
    assert uniform_level(_grid(), side=41) == (41, "41 x 41 = 1,681 vertices")
    assert uniform_level(_grid(), vertices=1681) == (41, "41 x 41 = 1,681 vertices")
    assert uniform_level(_grid()) == (41, "41 x 41 = 1,681 vertices")  # the default: the paper's 41 x 41
    # the old spelling of compare (--vertices 41 meant a 41 x 41 grid): one line saying what to write
    with pytest.raises(InputError, match=r"^--vertices is a vertex count now; for a 41 x 41 grid use --side 41"):
        uniform_level(_grid(), vertices=41)
    with pytest.raises(InputError, match="--side and --vertices: give one"):
        uniform_level(_grid(), side=41, vertices=1681)
    with pytest.raises(InputError, match="--side: need at least 2"):
        uniform_level(_grid(), side=1)


def test_vertices_of_a_mesh_receiver_is_a_midpoint_level_count():
    sph = _sphere()
    counts = uniform_counts(sph)
    # an icosphere of 642 vertices, 1,920 edges, 1,280 faces: level 1 adds its 1,920 edges
    assert counts[:3] == [642, 642 + 1920, 642 + 1920 + (2 * 1920 + 3 * 1280)]
    assert uniform_level(sph, vertices=counts[2]) == (2, f"midpoint level 2 = {counts[2]:,} vertices")
    assert uniform_level(sph) == (1, f"midpoint level 1 = {counts[1]:,} vertices")  # the equal-count level
    with pytest.raises(InputError, match="--side: receiver 'sphere' is a mesh, not a grid"):
        uniform_level(sph, side=41)
    with pytest.raises(InputError, match="uniform midpoint levels of 'sphere' give 642, 2562"):
        uniform_level(sph, vertices=41)


def test_compare_and_render_spell_side_and_vertices_alike():
    p = build_parser()
    c = p.parse_args(["compare", "default", "--side", "21"])
    assert (c.side, c.vertices) == (21, None)
    c = p.parse_args(["compare", "default", "--vertices", "441"])
    assert (c.side, c.vertices) == (None, 441)
    r = p.parse_args(["render", "default", "--side", "21"])
    assert (r.side, r.vertices) == (21, None)


def test_alpha_has_one_default_in_every_subcommand():
    """render took RefineConfig.alpha (0) and reproduce-paper ReproduceConfig.alpha (1): now both read
    RefineConfig's (on a flat receiver alpha changes nothing: test_refine.test_alpha_on_plane_changes_nothing)."""
    from harness.cli.options import dataclass_from_args
    from harness.cli.reproduce import config_from_args, default_alpha
    from prt.refine.config import RefineConfig

    p = build_parser()
    want = RefineConfig().alpha
    assert default_alpha() == want
    assert config_from_args(p.parse_args(["reproduce-paper"])).alpha == want
    assert dataclass_from_args(RefineConfig, p.parse_args(["render", "default", "--vertices", "500"])).alpha == want
    # given, it is used as given, in both
    assert config_from_args(p.parse_args(["reproduce-paper", "--alpha", "4"])).alpha == 4.0
    assert dataclass_from_args(RefineConfig, p.parse_args(["render", "default", "--alpha", "4"])).alpha == 4.0
    assert np.isfinite(want)
