"""What a precompute depends on: PrecomputeContext (validated once, immutable, picklable), occluders(),
the lighting of a context, and the Literal-typed settings whose one list of values the checks and the
command line read."""
import argparse
import dataclasses
import pickle
import typing

import numpy as np
import pytest

from prt.config import PRTConfig, check_config
from prt.errors import InputError
from prt.geometry.raytrace import RayCaster
from prt.lighting.coefficients import Weighting, check_k, lighting, truncate
from prt.refine import criteria
from prt.refine.config import Method, RefineConfig, _check
from prt.scene.model import Scene, default_scene, make_grid_object
from prt.transfer import PrecomputeContext, occluders
from prt.transfer.context import RAY_OFFSET_FRACTION
from prt.transfer.precompute import compute_transfer


def _scene():
    return default_scene(grid_vertices=5, width=8, height=8)


def test_for_scene_reads_the_config_and_the_scene_size():
    s = _scene()
    cfg = PRTConfig(R=8, k=17, weighting="magnitude", rel_threshold=1e-3, env_supersample=2)
    ctx = PrecomputeContext.for_scene(s, cfg)
    assert (ctx.R, ctx.k, ctx.weighting, ctx.rel_threshold, ctx.env_supersample) == (8, 17, "magnitude", 1e-3, 2)
    assert ctx.ray_offset == RAY_OFFSET_FRACTION * s.scale() and ctx.M == 6 * 8 * 8
    with pytest.raises(dataclasses.FrozenInstanceError):
        ctx.R = 16


@pytest.mark.parametrize("field, value, message", [
    ("R", 12, "R: must be a power of two"), ("R", 1, "R: must be a power of two"),
    ("rel_threshold", -0.1, "rel_threshold: must be a fraction in"), ("rel_threshold", 1.5, "rel_threshold"),
    ("rel_threshold", float("nan"), "rel_threshold"), ("ray_offset", -1e-4, "ray_offset"),
    ("ray_offset", float("inf"), "ray_offset"), ("k", -1, "k: expected a count >= 0 or 'all'"),
    ("k", "lots", "k: expected"), ("k", True, "k: expected"), ("k", 2.5, "k: expected"),
    ("weighting", "foo", "weighting: unknown 'foo', choose one of area, magnitude"),
    ("env_supersample", 0, "env_supersample"),
])
def test_context_validated_at_construction(field, value, message):
    kw = {"R": 8, field: value}
    with pytest.raises(InputError, match=message):
        PrecomputeContext(**kw)


def test_one_check_of_k():
    # the context, the config check, the truncation and the CLI option all give check_k's message
    for k in (-1, "some", 1.0):
        for run in (lambda: check_k(k), lambda: PrecomputeContext(R=4, k=k), lambda: truncate(np.ones((24, 3)), k)):
            with pytest.raises(InputError, match=r"^k: expected a count >= 0 or 'all'"):
                run()
        with pytest.raises(InputError, match=r"^--k: expected a count >= 0 or 'all'"):
            check_config(PRTConfig(k=k))
    assert check_k("all") == "all" and check_k(0) == 0 and check_k(np.int64(5)) == 5


def test_pickle_round_trip_gives_the_same_transfer():
    s = _scene()
    ctx = PrecomputeContext.for_scene(s, PRTConfig(R=4, k="all"))
    back = pickle.loads(pickle.dumps(ctx))
    assert back == ctx and hash(back) == hash(ctx) and back is not ctx
    # plain values only: no caster, no cache travels in it
    assert all(isinstance(getattr(ctx, f.name), (int, float, str)) for f in dataclasses.fields(ctx))
    g = s.objects[0]
    caster = occluders(s)
    a = compute_transfer(g.positions, g.normals, ctx, caster=caster)
    b = compute_transfer(g.positions, g.normals, back, caster=caster)
    assert a.rays == b.rays > 0
    for x, y in ((a.matrix.data, b.matrix.data), (a.matrix.indices, b.matrix.indices), (a.sqnorms, b.sqnorms)):
        np.testing.assert_array_equal(x, y)


def test_compute_transfer_takes_a_context():
    with pytest.raises(TypeError, match="PrecomputeContext"):
        compute_transfer(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), 4)
    with pytest.raises(TypeError):
        compute_transfer(np.zeros((1, 3)), np.array([[0.0, 1.0, 0.0]]), PrecomputeContext(R=4), None)  # keyword


def test_occluders():
    s = _scene()
    assert isinstance(occluders(s), RayCaster) and occluders(s).n_meshes == 2
    plane = Scene("plane", [make_grid_object("g", 2.0, 3)], s.camera, s.environment)
    assert occluders(plane) is None  # a lone plane shadows nothing


def test_lighting_of_a_context_is_the_memoised_lighting():
    s = _scene()
    ctx = PrecomputeContext.for_scene(s, PRTConfig(R=4, k=5, weighting="magnitude", env_supersample=2))
    got = ctx.lighting(s.environment)
    want = lighting(s.environment, 4, 5, weighting="magnitude", supersample=2)
    assert got.cube is want.cube and got.coeffs is want.coeffs  # the same memoised projection
    np.testing.assert_array_equal(got.kept, want.kept)
    assert np.count_nonzero(np.abs(got.kept).sum(axis=1)) == 5
    np.testing.assert_array_equal(ctx.lighting(s.environment, k="all").kept, want.coeffs)
    with pytest.raises(InputError, match="k: expected"):
        ctx.lighting(s.environment, k=-2)


def test_literal_fields_one_list_of_values():
    assert typing.get_args(Weighting) == ("area", "magnitude")
    assert typing.get_args(Method) == ("uniform", "adaptive")
    assert typing.get_args(criteria.Criterion) == tuple(criteria.CRITERIA) == tuple(criteria.EDGE_TERMS)
    with pytest.raises(InputError, match="^--weighting: unknown 'foo', choose one of area, magnitude$"):
        check_config(PRTConfig(weighting="foo"))
    with pytest.raises(InputError, match="^method: unknown 'foo', choose one of uniform, adaptive$"):
        _check(RefineConfig(method="foo"))
    with pytest.raises(InputError, match="^criterion: unknown 'foo', choose one of paper, lighting, family, midpoint$"):
        _check(RefineConfig(criterion="foo"))
    with pytest.raises(InputError, match="^weighting: unknown"):
        truncate(np.ones((24, 3)), 3, "foo")


def test_command_line_offers_the_literal_choices():
    from harness.cli.options import add_dataclass_args, dataclass_from_args, literal_choices

    assert literal_choices(PRTConfig) == {"weighting": ("area", "magnitude"), "storage": ("float32", "float16")}
    assert literal_choices(RefineConfig) == {"method": ("uniform", "adaptive"),
                                             "criterion": ("paper", "lighting", "family", "midpoint"),
                                             "priority": ("auto", "eps", "sqrt_area", "area_rms", "screen"),
                                             "split": ("red_green", "edge")}
    p = argparse.ArgumentParser(exit_on_error=False)
    add_dataclass_args(p, RefineConfig)
    assert "{uniform,adaptive}" in p.format_help() and "{paper,lighting,family,midpoint}" in p.format_help()
    rc = dataclass_from_args(RefineConfig, p.parse_args(["--method", "uniform", "--criterion", "lighting"]))
    assert (rc.method, rc.criterion) == ("uniform", "lighting")
    # the nested family config: --family.<field>, a tuple as a comma-separated list
    rc = dataclass_from_args(RefineConfig, p.parse_args(["--family.rotations", "7", "--family.window-deg", "30",
                                                         "--family.sun-elevations-deg", "10,20"]))
    assert (rc.family.rotations, rc.family.window_deg, rc.family.sun_elevations_deg) == (7, 30.0, (10.0, 20.0))
    assert rc.family.alternates is False and "--family.alternates" in p.format_help()
    with pytest.raises(argparse.ArgumentError, match="invalid choice"):
        p.parse_args(["--criterion", "foo"])
