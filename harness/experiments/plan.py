"""The expensive jobs of one scene's experiments, known before any runs (issue 16).

:func:`planned_jobs` lists, for a :class:`~harness.experiments.run.SceneRun`, every job of
:func:`~harness.experiments.run.run_scene` whose result lands in the disk cache, each with its
content-hash key (today's cache keys) so that a sweep (:mod:`harness.sweep`) can run them as tasks on
dask.distributed before the in-process ``run_scene`` reads them back:

* ``reference``: the converged Mitsuba reference of the scene under one environment, with its
  second-seed noise render and the pixel-centre AOVs (:func:`harness.mitsuba.reference.converged_reference`);
  key: :func:`harness.mitsuba.reference.cache_key` of its first render;
* ``transfer``: the transfer of one object that is not refined (:func:`harness.cache.transfer_key`);
* ``mesh``: one uniform or adaptive mesh of the receiver with its transfer
  (:meth:`SceneRun.refined_mesh`, :func:`harness.cache.refined_key`): every budget of the static ladders
  (Fig. 2, Fig. 3's uniform high quality and the equal-quality search's ladder, the sweep, alpha, the
  relighting experiment's meshes: uniform, each criterion and one family mesh per ``--families`` family;
  its held-out lightings need no reference).

None of these depends on another (a mesh's refinement casts its own rays against the scene's geometry
and needs no other object's transfer), so :attr:`Job.deps` is empty today; a job that needs another's
cached result names its key there.

What is not listed runs in the client, where its inputs live (run_scene, after the graph): every
evaluation (relight, raster, metrics: cheap beside a mesh, and they need the reference images and the
meshes together), the per-pixel truth and PRT's floor (one transfer per pixel of the scene, kept in
memory and not cached), the equal-quality search's bisection steps (which budgets they are depends on
the ladder's evaluations) and Mitsuba's error-against-time renders (uncached by design: they time
Mitsuba).

This is the one place that mirrors run_scene's choice of meshes: whoever adds an experiment to
run_scene adds its jobs here, and ``tests/test_sweep.py`` checks that after the planned jobs run,
``run_scene`` computes no mesh, transfer or reference of its own.
"""
from __future__ import annotations

import dataclasses
import os
from typing import NamedTuple


class Job(NamedTuple):
    """One cached job of a scene."""

    kind: str
    """"reference", "transfer" or "mesh" """
    key: str
    """its content-hash cache key (the graph's task key, with the kind)"""
    stage: str
    """what the progress bar shows: "reference", "transfer", "fig2", "fig3", "sweep", "alpha", "relighting" """
    args: tuple
    """what :func:`run_job` needs beside the scene: (environment, Mitsuba variant) for a reference, (object index,) for a
    transfer, (RefineConfig, lighting environment) for a mesh"""
    deps: tuple = ()
    """``(kind, key)`` of the jobs whose cached results this one reads (none today)"""


def _reference_job(run, env, variant, stage) -> Job:
    from harness.mitsuba.frame import reference_frame
    from harness.mitsuba.reference import cache_key

    sc = dataclasses.replace(run.scene, environment=env)
    key = cache_key(sc, run._spp(env), run.cfg.seed, variant, frame=reference_frame(env))
    return Job("reference", key, stage, (env, variant))


def mesh_job(run, stage, method, criterion, vertices, lighting_env=None, alpha=None, *, family=None,
             split="red_green") -> Job:
    from harness.cache import refined_key

    env = lighting_env or run.scene.environment
    a = float(run.cfg.alpha if alpha is None else alpha)
    rc = run.refine_config(method, criterion, vertices, a, family=family, split=split)
    return Job("mesh", refined_key(run.scene, run.index, rc, run.prt, env), stage, (rc, env))


def planned_jobs(run, variant: str) -> list:
    """Every cached job :func:`harness.experiments.run.run_scene` would run on ``run`` (a fresh
    :class:`SceneRun`), each once, in run_scene's order; ``variant``: the Mitsuba variant of the sweep
    (part of a reference's key)."""
    from harness.cache import transfer_key
    from harness.experiments.run import ALPHA_VALUES, is_curved

    cfg, b = run.cfg, run.budgets
    exps = set(cfg.list("experiments"))
    criteria = cfg.list("criteria")
    jobs = [_reference_job(run, run.scene.environment, variant, "reference")]
    jobs += [Job("transfer", transfer_key(run.scene, i, run.prt), "transfer", (i,))
             for i in range(len(run.scene.objects)) if i != run.index]
    if "fig2" in exps:
        jobs.append(mesh_job(run, "fig2", "uniform", "-", b.equal_count))
        jobs += [mesh_job(run, "fig2", "adaptive", c, b.equal_count) for c in criteria]
    if ("alpha" in exps or "fig2" in exps) and is_curved(run.scene.objects[run.index]):
        jobs += [mesh_job(run, "alpha", "adaptive", c, b.equal_count, alpha=a) for c in criteria for a in ALPHA_VALUES]
    if "fig3" in exps:
        jobs.append(mesh_job(run, "fig3", "uniform", "-", b.high_quality))
        jobs += [mesh_job(run, "fig3", "adaptive", c, n) for c in criteria for n in b.search]
    if "sweep" in exps:
        for n in b.sweep:
            jobs.append(mesh_job(run, "sweep", "uniform", "-", n))
            jobs += [mesh_job(run, "sweep", "adaptive", c, n) for c in criteria if n >= b.base]
    if "relighting" in exps:  # harness.experiments.relighting.meshes: no reference per held-out lighting
        from harness.experiments.relighting import (FAMILY_CRITERIA, family_meshes, parse_families, parse_splits,
                                                    split_alpha)

        n = b.equal_count
        jobs.append(mesh_job(run, "relighting", "uniform", "-", n))
        jobs += [mesh_job(run, "relighting", "adaptive", c, n) for c in criteria if c not in FAMILY_CRITERIA]
        jobs += [mesh_job(run, "relighting", "adaptive", c, n, alpha=split_alpha(s), family=f, split=s)
                 for c, f, s, _ in family_meshes(criteria, parse_families(cfg.families), parse_splits(cfg.splits))]
    seen, out = set(), []
    for j in jobs:
        if (j.kind, j.key) not in seen:
            seen.add((j.kind, j.key))
            out.append(j)
    return out


def is_cached(run, job: Job, *, thorough: bool = True) -> bool:
    """True when ``job``'s result is in ``run.cfg.cache_dir`` (then it is not run). ``thorough``: a transfer
    or mesh entry is read back (a corrupt one counts as absent: what the task checks); otherwise only its
    file is looked for (what the client checks before submitting: no entry is read). A reference counts
    as cached when its first render, its second-seed render, its AOVs and its completion mark
    (:func:`reference_done_path`, written once the whole convergence chain is cached: a worker killed
    between the first renders and the renders at raised spp leaves no mark, so the rerun task renders the
    rest) are there."""
    from harness.experiments.run import SECOND_SEED_OFFSET
    from harness.mitsuba.frame import reference_frame
    from harness.mitsuba.reference import cache_key

    cache = run._transfer_cache()
    if job.kind == "transfer":
        return cache.get_transfer(job.key) is not None if thorough else cache._tpath(job.key).is_file()
    if job.kind == "mesh":
        return cache.get_refined(job.key) is not None if thorough else cache._rpath(job.key).is_file()
    env, variant = job.args
    sc = dataclasses.replace(run.scene, environment=env)
    root = os.path.join(run.cfg.cache_dir, "reference")
    second = cache_key(sc, run._spp(env), run.cfg.seed + SECOND_SEED_OFFSET, variant, frame=reference_frame(env))
    aov = cache_key(sc, 1, 0, variant, "aov")
    return all(os.path.exists(os.path.join(root, f)) for f in
               (f"{job.key}.exr", f"{job.key}.json", f"{second}.exr", f"{second}.json", f"{aov}.aov.npz")) \
        and os.path.exists(reference_done_path(run, job))


def reference_done_path(run, job: Job) -> str:
    """The completion mark of reference ``job`` in ``run``'s cache: an empty file :func:`run_job` writes
    (atomically) after :meth:`SceneRun.reference_check` returned, every render of the convergence chain
    then cached."""
    return os.path.join(run.cfg.cache_dir, "reference", f"{job.key}.done")


def run_job(run, job: Job) -> dict:
    """Run ``job`` of ``run`` (a :class:`SceneRun` of the job's scene) unless its result is cached (checked
    again here: another worker may have written it since the client looked); returns
    ``{"kind", "key", "computed": bool, "rays": int, "renders": int}``. Writes only into the cache."""
    from harness.mitsuba.reference import render_count
    from prt.io import atomic_path

    r0, n0 = run.work["rays"], render_count()
    computed = not is_cached(run, job)
    if computed:
        if job.kind == "reference":
            from harness.mitsuba.variant import setup_mitsuba

            env, variant = job.args
            have = setup_mitsuba(verbose=False)[1]
            if have != variant:
                raise RuntimeError(f"reference job: this process renders with Mitsuba variant {have}, the sweep "
                                   f"fixed {variant} (part of the reference's cache key)")
            run.reference_check(env)
            with atomic_path(reference_done_path(run, job)) as tmp:  # the chain is cached: mark it done
                open(tmp, "wb").close()
        elif job.kind == "transfer":
            _object_transfer(run, job)
        else:
            run.refined_mesh(*job.args)
    return {"kind": job.kind, "key": job.key, "computed": computed, "rays": int(run.work["rays"] - r0),
            "renders": int(render_count() - n0)}


def _object_transfer(run, job) -> None:
    """The transfer of the non-refined object ``job.args[0]``, computed and cached as
    :meth:`SceneRun.other_transfers` does."""
    from prt.pipeline import object_transfer
    from prt.transfer.context import occluders

    (i,) = job.args
    t = object_transfer(run.scene, i, run.prt, caster=occluders(run.scene))
    run._transfer_cache().put_transfer(job.key, t)
    run.work["rays"] += t.rays
