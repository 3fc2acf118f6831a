"""The sweep file of ``prt-harness sweep SPEC.toml`` (schema and bad-input rows: docs/sweep.md).

A sweep is a grid: every scene x every environment x every cube-map resolution R is one *cell*, which
runs the requested experiments (:func:`harness.experiments.run.run_scene`) comparing uniform with
every criterion at every budget; criteria and budgets are columns of metrics.csv (``criterion``,
``setting``), not separate cells, so the uniform meshes a cell's criteria share are computed once.
Validated by pydantic with the scene files' conventions (:mod:`prt.scene.schema`: unknown keys
refused, strict types); every problem is one :class:`prt.errors.InputError` line naming the file and
the field.
"""
from __future__ import annotations

import dataclasses
import os
import tomllib
from pathlib import Path
from typing import Annotated

from pydantic import AfterValidator, Field, ValidationError, field_validator

from prt.config import MAX_SEED, MAX_SPP
from prt.errors import InputError, unknown_choice
from prt.scene.schema import EnvSourceSpec, Name, _Model


def _experiments(v):
    from harness.experiments.config import EXPERIMENTS

    msg = unknown_choice(v, EXPERIMENTS, "experiment")
    if msg:
        raise ValueError(msg)
    return v


class SweepSettings(_Model):
    """What every cell shares (the options of reproduce-paper of the same names)."""

    quick: bool = False
    width: int | None = Field(None, ge=1, le=8192)
    spp: int | None = Field(None, ge=1, le=1 << 20)
    k: int | str = "all"
    alpha: float | None = Field(None, ge=0.0, allow_inf_nan=False)
    experiments: Annotated[list[str], AfterValidator(_experiments)] = Field(
        default_factory=lambda: ["fig2", "fig3", "sweep"], min_length=1)
    seed: int = Field(0, ge=0, le=MAX_SEED)
    spp_sweep: list[Annotated[int, Field(ge=1, le=MAX_SPP)]] | None = None
    no_exr: bool = False

    @field_validator("k")
    @classmethod
    def _k(cls, v):
        if isinstance(v, str) and v != "all" or isinstance(v, int) and v < 1:
            raise ValueError(f"must be a positive integer or \"all\", got {v!r}")
        return v


class SweepSpec(_Model):
    """A sweep file."""

    name: Name | None = None
    scenes: list[str] = Field(min_length=1, max_length=10000)
    environments: list[EnvSourceSpec] = Field(default_factory=list, max_length=1000)
    own_environment: bool = True
    criteria: list[str] = Field(default_factory=lambda: ["paper", "lighting"], min_length=1)
    budgets: list[Annotated[int, Field(ge=2, le=1025)]] | None = None
    R: list[int] = Field(default_factory=lambda: [32], min_length=1, max_length=16)
    settings: SweepSettings = Field(default_factory=SweepSettings)

    @field_validator("criteria")
    @classmethod
    def _criteria(cls, v):
        from prt.refine.criteria import CRITERIA

        msg = unknown_choice(v, CRITERIA, "criterion")
        if msg:
            raise ValueError(msg)
        if len(set(v)) != len(v):
            raise ValueError(f"a criterion is listed twice: {v}")
        return v

    @field_validator("R")
    @classmethod
    def _r(cls, v):
        for r in v:
            if r < 2 or r & (r - 1):
                raise ValueError(f"each R must be a power of two >= 2, got {r}")
        if len(set(v)) != len(v):
            raise ValueError(f"an R is listed twice: {v}")
        return v

    @field_validator("scenes")
    @classmethod
    def _scenes(cls, v):
        if any(not s.strip() for s in v):
            raise ValueError("a scene is empty (give 'default', a shipped scene's name, 'suite' or a .toml path)")
        return v


def read_sweep_spec(path) -> SweepSpec:
    """Read and validate a sweep file (no scene is loaded)."""
    from prt.scene.parse import one_line, read_toml_text, validation_error

    where = os.fspath(path)
    try:
        data = tomllib.loads(read_toml_text(where, "sweep file"))
    except tomllib.TOMLDecodeError as exc:
        raise InputError(one_line(f"{where}: TOML syntax error: {exc}")) from None
    try:
        return SweepSpec.model_validate(data)
    except ValidationError as exc:
        raise validation_error(where, exc) from None


def cell_config(spec: SweepSpec, R: int, cache_dir: str):
    """The :class:`ReproduceConfig` of the cells at cube-map resolution ``R``."""
    from harness.cli.reproduce import default_alpha
    from harness.experiments.config import ReproduceConfig

    s = spec.settings
    return ReproduceConfig(quick=s.quick, width=s.width, R=int(R), k=s.k, spp=s.spp,
                           criteria=",".join(spec.criteria),
                           alpha=default_alpha() if s.alpha is None else float(s.alpha),
                           sweep_sides=",".join(str(b) for b in spec.budgets) if spec.budgets else None,
                           spp_sweep=",".join(str(x) for x in s.spp_sweep) if s.spp_sweep else None,
                           experiments=",".join(s.experiments), seed=s.seed, cache_dir=cache_dir,
                           no_exr=s.no_exr).resolved()


def sweep_cells(spec: SweepSpec, where, *, cache_dir: str, max_memory=None) -> tuple:
    """``([(scene, ReproduceConfig), ...], skipped)``: the grid's cells in order (scene, then environment,
    then R). A cell's scene is named ``<scene>`` when the grid has one environment and one R, else
    ``<scene>-<environment>-R<R>`` (its folder in the report); scene paths are relative to the sweep file."""
    from harness.cli.scenes import BUILTIN, SUITE_WORDS, load_scene, resolve_many
    from prt.scene.build import _build_env
    from prt.scene.schema import SceneSpec

    base = Path(os.fspath(where)).resolve().parent
    specs = []
    for i, s in enumerate(spec.scenes):
        p = s if s in BUILTIN or s in SUITE_WORDS or os.path.isabs(s) or not s.endswith(".toml") else os.fspath(base / s)
        try:
            specs += resolve_many([p])
        except InputError as exc:
            raise InputError(f"{where}: scenes[{i}]: {exc}") from None
    skipped = [f"{p}: {why}" for p, why in specs if why]
    scenes = [load_scene(p, max_memory=max_memory) for p, why in specs if not why]
    holder = SceneSpec.model_validate({"environment": {"sky": {}}, "object": [{"grid": {"size": 1.0, "vertices": 2}}]})
    envs = [_build_env(e, holder, base, os.fspath(where), f"environments[{i}]") for i, e in enumerate(spec.environments)]
    if not spec.own_environment and not envs:
        raise InputError(f"{where}: own_environment: false needs at least one [[environments]] table")
    n_env = len(envs) + (1 if spec.own_environment else 0)
    cells = []
    for scene in scenes:
        cell_envs = ([scene.environment] if spec.own_environment else []) + envs
        for env in cell_envs:
            for R in spec.R:
                name = scene.name if n_env == 1 and len(spec.R) == 1 else f"{scene.name}-{env.name}-R{R}"
                cells.append((dataclasses.replace(scene, environment=env, name=name), cell_config(spec, R, cache_dir)))
    return cells, skipped
