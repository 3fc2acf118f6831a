"""The relighting experiment (issue 13): meshes refined for one lighting, for none, or for a family of
lightings, judged under lightings they were not refined for.

For each scene, at the equal-vertex budget (``budgets.equal_count``): uniform, each requested criterion
(``paper``, ``lighting``) and one ``family`` mesh per family of ``--families`` (default ``45:19``: the
scene's environment rotated about +y by 19 angles evenly spaced over +-45 degrees, endpoints included).
Every mesh is evaluated under one test set per scene (:func:`lighting_set`):

* the scene's own environment (rotation 0, ``held_out = "own"``);
* rotations half-way between neighbouring members of each family (at most
  :data:`MAX_BETWEEN_PER_FAMILY` of them, evenly picked), inside the window (``"inside"``);
* rotations outside a window (:data:`OUTSIDE_ANGLES_DEG`, those beyond it: ``"outside"``);
* the scene's alternate environments (``Scene.extra_environments``: ``"alternate"``).

Which set a test lighting is in depends on the mesh (:func:`held_out_kind`): a family mesh is judged
against its own family's window, members and in-between rotations; ``uniform``, ``paper`` and
``lighting`` have no window of their own and are held to the first family's. A test lighting that
happens to be a member of a mesh's family (or an alternate of a family that includes the alternates)
is ``"member"`` for that mesh, another family's in-between rotation inside its window ``"other"``;
both are left out of its held-out figures. An in-between rotation is never a member of the family it
was made for (:func:`lighting_set` checks it).

The measure is the mesh error alone (``mesh_rmse``: the mesh's Gouraud PRT against per-pixel PRT,
:meth:`harness.experiments.run.SceneRun.mesh_rmse_under`): it needs no Mitsuba reference per lighting
(a converged reference for each of ~25 lightings would cost far more than the whole rest of a run), and
the per-pixel transfer is lighting-independent, so each lighting costs one projection of the map, one
relight per mesh and one per-pixel relight.
"""
from __future__ import annotations

import dataclasses
import math
import time
from typing import NamedTuple

import numpy as np

from harness.experiments.config import ReproduceConfig
from prt.errors import InputError

#: the experiment's name in metrics.csv and --experiments
EXPERIMENT = "relighting"

#: rotations (degrees, about +y, added to the scene environment's rotate_y) tested outside a window:
#: those beyond the window of the mesh judged are "outside" for it (issue 13: e.g. +-60, +-90, 135, 180)
OUTSIDE_ANGLES_DEG = (-90.0, -60.0, 60.0, 90.0, 135.0, 180.0)

#: at most this many in-between rotations per family (evenly picked from its K - 1 midpoints): the
#: +-45 deg / 19 family's 18 midpoints all, a 360-degree / 72 family's 71 thinned to 18, so a scene's
#: test set stays at ~25-45 lightings (each costs a projection and a relight per mesh)
MAX_BETWEEN_PER_FAMILY = 18

#: two rotations closer than this (degrees) are the same rotation (angles are sums of decimal degrees)
SAME_ANGLE_DEG = 1e-6

#: the values of metrics.csv ``held_out`` for this experiment
HELD_OUT = ("own", "inside", "outside", "alternate", "member", "other")

#: the default --families
DEFAULT_FAMILIES = ReproduceConfig.families


def _family_cls():
    """``prt.refine.config.Family`` (issue 13's prt side)."""
    from prt.refine.config import Family

    return Family


def parse_families(text: str, option: str = "--families") -> list:
    """``Family`` objects of ``text``: comma-separated ``WINDOW:COUNT`` (rotations about +y evenly spaced over
    +-WINDOW degrees, COUNT of them, endpoints included), ``WINDOW:COUNT+alt`` (the same plus the scene's
    alternate environments) or ``alt`` (the scene's environment and its alternates only), each optionally
    with ``@OWN``, the environment's own weight (``Family.own_weight``; e.g. ``45:19@0``: the members alone).
    Bad text raises :class:`prt.errors.InputError` naming ``option``."""
    Family = _family_cls()
    out = []
    for tok in [t.strip() for t in str(text).split(",") if t.strip()]:
        alt = False
        spec, own = tok, {}
        if "@" in spec:
            spec, _, w = spec.partition("@")
            try:
                own = {"own_weight": float(w)}
            except ValueError:
                raise InputError(f"{option}: expected a number after @ (the environment's own weight), got {tok!r}") \
                    from None
            from prt.refine.config import MAX_OWN_WEIGHT

            if not (math.isfinite(own["own_weight"]) and 0 <= own["own_weight"] <= MAX_OWN_WEIGHT):
                raise InputError(f"{option}: the own weight after @ must be in [0, {MAX_OWN_WEIGHT:g}], got {w!r} "
                                 f"in {tok!r}")
        if spec == "alt":
            out.append(Family(rotations=1, window_deg=0.0, alternates=True, **own))
            continue
        if spec.endswith("+alt"):
            alt, spec = True, spec[: -len("+alt")]
        parts = spec.split(":")
        try:
            if len(parts) != 2:
                raise ValueError
            window, count = float(parts[0]), int(parts[1])
        except ValueError:
            raise InputError(f"{option}: expected WINDOW:COUNT[+alt] or alt (e.g. 45:19,180:72), got {tok!r}") from None
        if not (math.isfinite(window) and 0 <= window <= 180):
            raise InputError(f"{option}: window must be between 0 and 180 degrees, got {parts[0]!r} in {tok!r}")
        from prt.refine.config import MAX_ROTATIONS

        if not 1 <= count <= MAX_ROTATIONS:
            raise InputError(f"{option}: count must be in 1 .. {MAX_ROTATIONS}, got {count} in {tok!r}")
        if window == 0 and count > 1:
            raise InputError(f"{option}: a window of 0 degrees holds one rotation (0:1), got {count} in {tok!r}")
        out.append(Family(rotations=count, window_deg=window, alternates=alt, **own))
    if not out:
        raise InputError(f"{option}: expected at least one family (e.g. 45:19), got {text!r}")
    labels = [f.label() for f in out]
    if len(set(labels)) != len(labels):
        raise InputError(f"{option}: the same family twice in {text!r}")
    return out


def family_name(criterion: str, family) -> str:
    """The criterion column of a family mesh: ``"family ±45°/19"`` (``Family.label``: ``+alt`` when it
    includes the alternates)."""
    return f"{criterion} {family.label()}"


class HeldOutLighting(NamedTuple):
    """One lighting of a scene's test set."""

    environment: object
    """prt.scene.model.Environment"""
    rotation_deg: float | None
    """rotation about +y relative to the scene's environment (None: an alternate map)"""
    alternate: bool


def _between(family) -> np.ndarray:
    """``(m,) float64``: midpoints of neighbouring members of ``family`` (degrees), at most
    :data:`MAX_BETWEEN_PER_FAMILY`, evenly picked."""
    a = np.sort(np.asarray(family.angles(), np.float64))
    if len(a) < 2:
        return np.zeros(0)
    turn = bool(getattr(family, "full_turn", False))
    if turn:  # the last member's neighbour is the first, a turn later
        a = np.append(a, a[0] + 360.0)
    mid = 0.5 * (a[:-1] + a[1:])
    if len(mid) > MAX_BETWEEN_PER_FAMILY:  # evenly along the window, or around the circle for a full turn
        pick = np.linspace(0, len(mid) - (0 if turn else 1), MAX_BETWEEN_PER_FAMILY, endpoint=not turn)
        mid = mid[np.unique(np.round(pick).astype(int) % len(mid))]
    return mid


def _between_all(family) -> np.ndarray:
    """``(m,) float64``: every in-between rotation of ``family`` that :func:`_between` picks, wrapped."""
    return np.asarray([_wrap(x) for x in _between(family)], np.float64)


def _wrap(deg: float) -> float:
    """Degrees to (-180, 180]."""
    w = math.fmod(float(deg), 360.0)
    w = w - 360.0 if w > 180.0 else (w + 360.0 if w <= -180.0 else w)
    return 0.0 if abs(w) < SAME_ANGLE_DEG else w


def is_member(family, rotation_deg) -> bool:
    """True when the rotation (degrees) is one of ``family``'s members (rotations equal modulo 360)."""
    if rotation_deg is None:
        return False
    r = _wrap(rotation_deg)
    return any(abs(_wrap(r - a)) < SAME_ANGLE_DEG for a in np.asarray(family.angles(), np.float64))


def lighting_set(scene, families) -> list:
    """The scene's test set (:class:`HeldOutLighting`, in this order): its own environment, each family's
    in-between rotations (:func:`_between`), :data:`OUTSIDE_ANGLES_DEG`, then its alternates; rotations
    unique modulo 360. Raises ``AssertionError`` if an in-between rotation were a member of the family it
    was made for (it cannot be: members are evenly spaced)."""
    from prt.scene.model import rotated

    base = scene.environment
    angles = [0.0]
    for fam in families:
        for m in _between(fam):
            assert not is_member(fam, m), (fam, m)
            angles.append(float(m))
    angles.extend(float(a) for a in OUTSIDE_ANGLES_DEG)
    seen, out = [], []
    for a in angles:
        w = _wrap(a)
        if any(abs(_wrap(w - s)) < SAME_ANGLE_DEG for s in seen):
            continue
        seen.append(w)
        env = rotated(base, w)  # the base itself at 0; named "<name> rotated +22.5°"
        out.append(HeldOutLighting(env, w, False))
    for env in scene.extra_environments or []:
        out.append(HeldOutLighting(env, None, True))
    return out


def held_out_kind(test: HeldOutLighting, family) -> str:
    """Which set ``test`` is in for a mesh refined for ``family`` (a mesh without a family of its own is
    passed the first family): ``"own"`` (the scene's own environment), ``"member"`` (a lighting of the
    family: not held out), ``"inside"`` (one of the family's in-between rotations), ``"outside"`` (beyond
    its window), ``"alternate"``, or ``"other"`` (inside the window but another family's in-between
    rotation: left out of this mesh's figures, so that they do not depend on which other families run)."""
    if test.alternate:
        return "member" if family.alternates else "alternate"
    if test.rotation_deg == 0:
        return "own"
    if is_member(family, test.rotation_deg):
        return "member"
    if abs(test.rotation_deg) > float(family.window_deg) + SAME_ANGLE_DEG:
        return "outside"
    mids = _between_all(family)
    return "inside" if len(mids) and np.abs(mids - test.rotation_deg).min() < SAME_ANGLE_DEG else "other"


class Mesh(NamedTuple):
    """One mesh of the experiment."""

    variant: object
    """harness.experiments.run.Variant"""
    label: str
    """its criterion column (``"-"`` for uniform, ``"family ±45°/19"`` for a family mesh)"""
    family: object
    """the family it was refined for, or None"""


FAMILY_CRITERIA = ("family", "midpoint")
#: the experiment's splits (``--splits``): :attr:`prt.refine.config.RefineConfig.split`'s names, and ``edge_flip``,
#: edge splits followed by :attr:`prt.refine.config.RefineConfig.flip` (:meth:`harness.experiments.run.SceneRun.refine_config`)
SPLITS = ("red_green", "edge", "edge_flip")
#: what ends a family mesh's label, per split (:func:`family_meshes`; red-green, the default, adds nothing), the
#: longest first (:func:`claims_rows` strips them)
SPLIT_SUFFIXES = {"edge_flip": "edge flip", "edge": "edge"}


def parse_splits(text: str, option: str = "--splits") -> list:
    """``"red_green,edge"`` -> ``["red_green", "edge"]`` (:data:`SPLITS`' names, each once); a one-line
    InputError naming ``option`` otherwise."""
    names = [s.strip() for s in str(text).split(",") if s.strip()]
    if not names:
        raise InputError(f"{option}: expected at least one of {', '.join(SPLITS)}, got {text!r}")
    for s in names:
        if s not in SPLITS:
            raise InputError(f"{option}: expected {', '.join(SPLITS[:-1])} or {SPLITS[-1]}, got {s!r}")
    if len(set(names)) != len(names):
        raise InputError(f"{option}: the same split twice in {text!r}")
    return names


def family_meshes(criteria, families, splits=("red_green",)) -> list:
    """``[(criterion, family, split, label), ...]``: the experiment's family meshes, one per family-prior
    criterion of ``criteria`` (``family``, ``midpoint``; ``family`` when there is none), family and split."""
    out = []
    for c in [c for c in criteria if c in FAMILY_CRITERIA] or ["family"]:
        for fam in families:
            for split in splits:
                if c == "midpoint" and split == "edge_flip":  # RefineConfig.flip does not take the midpoint criterion
                    continue
                suffix = f" {SPLIT_SUFFIXES[split]}" if split in SPLIT_SUFFIXES else ""
                out.append((c, fam, split, family_name(c, fam) + suffix))
    return out


def split_alpha(split: str):
    """Eq. 4's alpha of a family mesh with ``split``: None (the run's ``--alpha``) for red-green, 0 for edge
    splits, which do not take the normal-angle term (:func:`prt.refine.edgesplit.check_edge_config`)."""
    return 0.0 if split in ("edge", "edge_flip") else None


def meshes(run, criteria, families, splits=("red_green",)) -> list:
    """The experiment's meshes (:class:`Mesh`) at ``run.budgets.equal_count``: uniform, each criterion of
    ``criteria`` without a prior (``paper``, ``lighting``), and the family meshes (:func:`family_meshes`)."""
    n = run.budgets.equal_count
    out = [Mesh(run.variant("uniform", "-", n), "-", None)]
    for c in criteria:
        if c not in FAMILY_CRITERIA:
            out.append(Mesh(run.variant("adaptive", c, n), c, None))
    for c, fam, split, label in family_meshes(criteria, families, splits):
        v = run.variant("adaptive", c, n, alpha=split_alpha(split), family=fam, split=split)
        out.append(Mesh(dataclasses.replace(v, criterion=label), label, fam))
    return out


def run_relighting(run, criteria, families, *, splits=("red_green",), step=None) -> tuple:
    """The experiment on one :class:`~harness.experiments.run.SceneRun` (through its memoised meshes,
    lightings and mesh errors): ``(rows, info)``. ``rows``: metrics.csv rows (``experiment =
    "relighting"``, ``environment`` the test lighting's name, ``rotation_deg``, ``held_out``), one per
    (mesh, test lighting); ``info``: ``{"meshes", "lightings", "refine_s", "projection_s", "evaluate_s",
    "families", "windows"}`` (the seconds of making the meshes, of projecting the test lightings onto the
    cube map's Haar basis and of the mesh-error evaluations; the family labels and half-widths).
    :func:`harness.experiments.run.run_scene` appends the rows to ``run.rows`` and keeps ``info`` as
    ``run.relighting`` (what the report reads). ``step(text)``, if given, is told the progress (the
    reproduction's progress bar)."""
    t0 = time.perf_counter()
    ms = meshes(run, criteria, families, splits)
    t1 = time.perf_counter()
    tests = lighting_set(run.scene, families)
    primary = families[0]
    if step is not None:
        step(f"relighting: projecting {len(tests)} lightings")
    run.lightings_of([t.environment for t in tests])  # the rotations of one map in one pass, held by the run
    t2 = time.perf_counter()
    projection_s = t2 - t1
    rows = []
    for i, t in enumerate(tests):
        if step is not None:
            step(f"relighting {i + 1}/{len(tests)}")
        for m in ms:
            me = run.mesh_rmse_under(m.variant, t.environment)
            rec = m.variant.receiver
            row = {"scene": run.scene.name, "experiment": EXPERIMENT, "method": m.variant.method,
                   "criterion": m.label, "setting": m.variant.setting, "environment": t.environment.name,
                   "vertices": rec.n_vertices, "triangles": len(rec.faces),
                   "data_bytes": m.variant.transfers[run.index].nbytes,
                   "rotation_deg": "" if t.rotation_deg is None else t.rotation_deg,
                   "held_out": held_out_kind(t, m.family or primary),
                   "precompute_s": float(m.variant.stats.get("total_s", 0.0)),
                   "rays": int(m.variant.stats.get("rays", 0)), "alpha": "" if m.variant.alpha is None else m.variant.alpha,
                   **me}
            rows.append(row)
    info = {"meshes": len(ms), "lightings": len(tests), "refine_s": t1 - t0, "projection_s": projection_s,
            "evaluate_s": time.perf_counter() - t2,
            "families": [f.label() for f in families],
            "windows": [float(f.window_deg) for f in families],
            "own_weights": [float(f.own_weight) for f in families]}
    return rows, info


def _rows(run):
    return [r for r in run.rows if r.get("experiment") == EXPERIMENT]


def ratios(run) -> dict:
    """``{criterion: [(row, ratio to uniform's mesh_rmse under the same lighting)]}`` of the experiment's
    adaptive rows (NaN where uniform's is 0 or missing)."""
    rows = _rows(run)
    uni = {r["environment"]: r for r in rows if r["method"] == "uniform"}
    out = {}
    for r in rows:
        if r["method"] == "uniform":
            continue
        u = uni.get(r["environment"])
        ur = float(u["mesh_rmse"]) if u is not None else float("nan")
        ratio = float(r["mesh_rmse"]) / ur if ur > 0 else float("nan")
        out.setdefault(r["criterion"], []).append((r, ratio))
    return out


#: relighting.csv's columns (:func:`table`)
TABLE_COLUMNS = ["scene", "criterion", "vertices", "own_ratio", "inside_mean", "inside_max", "inside_n",
                 "outside_mean", "outside_max", "outside_n", "alternate_mean", "alternate_max", "alternate_n",
                 "worse", "held_out_n", "uniform_own_mesh_rmse", "mesh_rmse_own"]


def _stats(vals) -> tuple:
    v = np.asarray([x for x in vals if np.isfinite(x)], np.float64)
    if not len(v):
        return float("nan"), float("nan"), 0
    return float(v.mean()), float(v.max()), int(len(v))


def worse_than_uniform(row, uniform_row) -> bool:
    """The judgement of one held-out lighting: ``row`` is not better than ``uniform_row`` by
    :func:`harness.experiments.judging.better_quality` judged by mesh error (noise-free: no tolerance,
    mesh RMSE strictly lower; the experiment measures mesh RMSE alone, so it decides)."""
    from harness.experiments.judging import MESH_ERROR, better_quality

    ok, _ = better_quality(row, uniform_row, judged_by=MESH_ERROR, region="whole")
    return not ok


def table(run) -> list:
    """One row per adaptive mesh of the experiment (dicts with :data:`TABLE_COLUMNS`): its mesh-error
    ratio to uniform under the scene's own lighting, mean / max / count of the ratios under the held-out
    lightings inside its window, outside it and the alternates, and how many of all its held-out
    lightings (inside, outside, alternates) it is worse than uniform under (:func:`worse_than_uniform`).
    Ratios are means of per-lighting ratios."""
    rows = _rows(run)
    uni = {r["environment"]: r for r in rows if r["method"] == "uniform"}
    out = []
    for crit, pairs in ratios(run).items():
        by = {k: [x for r, x in pairs if r["held_out"] == k] for k in HELD_OUT}
        own = next((r for r, _ in pairs if r["held_out"] == "own"), None)
        own_ratio = next((x for r, x in pairs if r["held_out"] == "own"), float("nan"))
        held = [r for r, _ in pairs if r["held_out"] in ("inside", "outside", "alternate")]
        worse = sum(worse_than_uniform(r, uni[r["environment"]]) for r in held if r["environment"] in uni)
        t = {"scene": run.scene.name, "criterion": crit, "vertices": pairs[0][0]["vertices"], "own_ratio": own_ratio,
             "worse": worse, "held_out_n": len(held),
             "uniform_own_mesh_rmse": next((float(r["mesh_rmse"]) for r in uni.values() if r["held_out"] == "own"),
                                           float("nan")),
             "mesh_rmse_own": float(own["mesh_rmse"]) if own is not None else float("nan")}
        for k in ("inside", "outside", "alternate"):
            t[f"{k}_mean"], t[f"{k}_max"], t[f"{k}_n"] = _stats(by[k])
        out.append(t)
    return out


def window_claims(run) -> list:
    """claims.csv rows (keys of :data:`harness.experiments.claims.CLAIM_COLUMNS`): per adaptive mesh of the
    experiment, "better than uniform under every held-out lighting of its window", judged by mesh error
    (:func:`worse_than_uniform` on each lighting ``held_out = "inside"``): ``holds`` "yes" when it is worse
    under none, the measured value "<n> of <m> worse; mean / max ratio ...". A family mesh's window is its
    own; the others are held to the first family's."""
    from harness.experiments.judging import MESH_ERROR

    rows = _rows(run)
    uni = {r["environment"]: r for r in rows if r["method"] == "uniform"}
    info = getattr(run, "relighting", {}) or {}
    first = (info.get("families") or ["the first family"])[0]
    out = []
    for crit, pairs in ratios(run).items():
        inside = [(r, x) for r, x in pairs if r["held_out"] == "inside" and r["environment"] in uni]
        if not inside:
            continue
        worse = [r for r, _ in inside if worse_than_uniform(r, uni[r["environment"]])]
        mean, mx, n = _stats([x for _, x in inside])
        window = crit.split(" ", 1)[1] if crit.split(" ", 1)[0] in FAMILY_CRITERIA else f"{first} (the first family's)"
        for suffix in SPLIT_SUFFIXES.values():  # "family ±45°/19 edge": the window is the family's, ±45°/19
            if window.endswith(f" {suffix}"):
                window = window.removesuffix(f" {suffix}")
                break
        holds = "yes" if not worse else "no"
        out.append({"scene": run.scene.name, "claim": "better than uniform under every held-out lighting of its window",
                    "criterion": crit, "region": "whole", "judged_by": MESH_ERROR,
                    "paper_value": "- (not the paper's: issue 13; PRT relights, so a mesh should hold up when the light moves)",
                    "measured_value": f"{holds} ({len(worse)} of {n} worse); mesh RMSE ratio to uniform mean "
                                      f"{mean:.3g}, max {mx:.3g} over the {n} in-between rotations of {window}",
                    "decided_by": "mesh_rmse", "holds": holds, "at_least_paper": "-", "matches_paper": "-"})
    return out
