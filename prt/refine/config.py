"""Settings and result of the subdivision of one scene object (:func:`prt.refine.refine_scene`)."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, get_args

import numpy as np

from prt.errors import InputError, check_choice
from prt.refine import criteria as _crit
from prt.refine.criteria import Criterion
from prt.scene.model import Scene
from prt.scene.schema import MAX_FAMILY_ROTATIONS as MAX_ROTATIONS  # the most rotations a Family takes
from prt.transfer.matrix import Transfer


#: the subdivision methods: the one list of their names
Method = Literal["uniform", "adaptive"]

#: how an adaptive pass splits (:attr:`RefineConfig.split`): the one list of their names
Split = Literal["red_green", "edge"]

#: how a pass ranks the triangles (:func:`prt.refine.criteria.priority`): the one list of their names
Priority = Literal["auto", "eps", "sqrt_area", "area_rms", "screen"]

#: the priorities that weigh a face by its pixels in the scene camera's image (the mesh then depends on the
#: camera: :func:`harness.cache.refined_key` hashes it)
SCREEN_PRIORITIES = ("screen",)

#: degrees within which a family's rotation counts as the environment itself (:meth:`Family.own_index`: the
#: window's middle angle of an odd count comes out of ``linspace`` within rounding of 0)
OWN_ANGLE_DEG = 1e-9


#: the largest :attr:`Family.own_weight` (members' worth): beyond it the family is the environment alone in all
#: but rounding; the ``lighting`` criterion is that
MAX_OWN_WEIGHT = 1e6

#: how a lighting family's members count in the family criterion (:attr:`Family.weights`)
FamilyWeights = Literal["equal", "relative"]

#: per priority, the factor by which a 1-to-4 split lowers a face's priority at most, under the assumption that a
#: child's edge terms do not exceed its parent's (a hard shadow boundary keeps its jump, a smooth one halves it):
#: ``sqrt(1 / 4)`` for the priorities that weigh by sqrt(area) or sqrt(pixels); ``eps`` keeps a jump's whole
#: difference however small the face (None: no band, Eq. 4's passes as the paper's). See ``RefineConfig.band``.
PASS_BAND = {"eps": None, "sqrt_area": 0.5, "area_rms": 0.5, "screen": 0.5}

#: the priority "auto" resolves to, per criterion. Eq. 4 (``paper``) stays exactly the paper's unless asked;
#: the lighting-prior criteria rank by sqrt(pixels) x eps (``screen``: the share of the image's L2 error, the
#: mean over its pixels, that the harness measures). Chosen from mesh error at 1,681 vertices (quick settings,
#: ratio to uniform, ``reproduce-paper --quick --experiments relighting --families 45:19,180:72``), before
#: (sqrt_area, no pass band) -> after (screen with the band), on default / bunny_rooitou / spot_studio /
#: torus_rooitou / potsdamer_overcast:
#: ``lighting`` own 0.433 / 0.559 / 0.576 / 0.557 / 0.544 -> 0.317 / 0.551 / 0.495 / 0.519 / 0.429;
#: ``family`` +-180 deg / 72 in-between mean 1.021 / 0.956 / 0.920 / 0.877 / 0.501 -> 0.977 / 0.904 / 0.859 /
#: 0.735 / 0.432; +-45 deg / 19 inside mean 0.834 / 0.922 / 0.859 / 0.603 / 0.582 -> 0.801 / 0.890 / 0.805 /
#: 0.567 / 0.428, inside max 0.977 / 1.026 / 0.965 / 0.934 / 0.609 -> 0.915 / 1.097 / 0.881 / 0.910 / 0.464
#: (bunny_rooitou's max is the one figure that got worse). ``lighting``'s held-out means rise a little on
#: default and bunny_rooitou (1.214 -> 1.246, 1.149 -> 1.162): it fits its own lighting better. It ties the
#: mesh to the scene's camera (a far, grazing or hidden face gets little or nothing); sqrt_area is the
#: view-independent choice (area_rms within 0.02 of sqrt_area everywhere, a screen form of area_rms within
#: 0.02 of screen). These figures predate the pixel density sampled at four points of a face
#: (:data:`prt.refine.adaptive.DENSITY_POINTS`; before, at its centroid). The relighting experiment of
#: reproduce-paper measures the defaults on every run.
AUTO_PRIORITY = {"paper": "eps", "lighting": "screen", "family": "screen", "midpoint": "screen"}


@dataclass(frozen=True)
class Family:
    """A family of lightings a mesh is refined for (the prior of the ``family`` and ``midpoint``
    criteria): the scene's environment rotated about the up axis (+y) by ``rotations`` angles evenly
    spaced over ``[-window_deg, +window_deg]`` (endpoints included; one rotation is the environment
    itself; a full turn, ``window_deg = 180``, has ``rotations`` members ``360 / rotations`` apart, 0 one of
    them, so +180 and -180, one lighting, are not both counted), optionally with the sun's elevation varied (procedural skies only) and the scene's
    alternate environments added.

    A rotation family cannot move a sun up or down, or change its colour or size: a day's arc needs
    ``sun_elevations_deg`` on a procedural sky; a captured map has no sun to move."""

    rotations: int = 19
    """count of rotations about the up axis in the window (1: the environment alone)"""
    window_deg: float = 45.0
    """half-width of the rotation window in degrees (rotations cover -window..+window; 180: a full turn, rotations 360/rotations apart with 0 among them)"""
    alternates: bool = False
    """also refine for the scene's alternate environments ([[environment.alternates]])"""
    sun_elevations_deg: tuple = ()
    """procedural sky only: sun elevations in degrees to combine with every rotation (empty: the sky's own)"""
    weights: FamilyWeights = "relative"
    """how the members count in the RMS edge term, beside :meth:`prior`: "equal" (each member's radiance
    differences as they are), "relative" (each member's radiance times sqrt(mean U / U_k), U_k its error scale on the base mesh:
    the sum over the base faces of their pixels in the camera's image, under the screen priority, or their
    area, times the mean squared edge difference; so that, under the screen priority, a member whose shadows
    the camera barely sees counts as much as one whose shadows fill the view, as the relighting experiment's
    mean of per-lighting ratios weighs every lighting alike; prt.refine.adaptive.member_weights). A
    threshold (``RefineConfig.threshold``) then applies to the weighted edge terms"""
    own_weight: float = 1.0
    """the environment itself, the lighting the scene was authored with, counts this many members more in the
    family criterion's mean of squared radiance differences (:meth:`prior`, on top of ``weights``): 1
    (default) once more than the others, so twice where it is also the window's rotation 0; 0: the members
    alone, evenly. Where no member is the environment itself (an even count of rotations in a window, or sun
    elevations), :meth:`members` adds it last with this weight. Chosen from the quick relighting experiment
    (docs/criteria.md): with edge splits it lowered the own lighting's mesh error by 7-16 % on the four sun
    scenes while the in-between rotations' mean moved by less than 0.01 (their largest ratio fell on three,
    rose from 0.64 to 0.71 on the torus)"""

    def angles(self) -> np.ndarray:
        """``(rotations,) float64`` rotation angles in degrees (evenly over the window; over a full turn
        without its repeated end, so no lighting is counted twice)."""
        if self.rotations == 1:
            return np.zeros(1)
        w, k = float(self.window_deg), int(self.rotations)
        if self.full_turn:  # k steps of 360 / k, centred so that 0 (the environment itself) is one
            return (np.arange(k) - k // 2) * (360.0 / k)
        return np.linspace(-w, w, k)

    @property
    def full_turn(self) -> bool:
        """True when the window is the whole circle (``window_deg = 180``)."""
        return float(self.window_deg) >= 180.0

    def label(self) -> str:
        """Short name, e.g. ``"±45°/19"`` (``+alt`` with alternates, ``x20,40°up`` with elevations, ``own W``
        and the :attr:`weights` after a space where they are not the defaults)."""
        s = f"±{float(self.window_deg):g}°/{int(self.rotations)}"
        if self.sun_elevations_deg:
            s += "x" + ",".join(f"{float(e):g}" for e in self.sun_elevations_deg) + "°up"
        s += "+alt" if self.alternates else ""
        s += "" if self.own_weight == Family.own_weight else f" own {float(self.own_weight):g}"
        return s + ("" if self.weights == Family.weights else f" {self.weights}")

    def members(self, environment, alternates=()) -> list:
        """The family's environments: ``environment`` (a :class:`prt.scene.model.Environment`) rotated by
        each of :meth:`angles` (``rotate_y`` added; with ``sun_elevations_deg``, the procedural sky
        re-made at each elevation first), then ``alternates`` when :attr:`alternates` is set, then
        ``environment`` itself when :attr:`own_weight` is above 0 and no rotation is 0 (:meth:`own_index`;
        with sun elevations always, even where one of them is the sky's own: its two columns then carry
        the environment's weight together). :meth:`n_members` counts them."""
        from prt.scene.model import rotated, with_sun_elevation

        check_family(self)
        bases = [environment]
        if self.sun_elevations_deg:
            bases = [with_sun_elevation(environment, float(e)) for e in self.sun_elevations_deg]
        out = [rotated(b, float(a)) for b in bases for a in self.angles()]
        if self.alternates:
            out += list(alternates)
        if self.own_weight > 0 and self.own_index() is None:
            out.append(environment)  # the prior's own lighting (prior)
        return out

    def n_members(self, n_alternates: int = 0) -> int:
        """How many environments :meth:`members` gives with ``n_alternates`` alternates."""
        n = int(self.rotations) * max(1, len(self.sun_elevations_deg))
        n += int(n_alternates) if self.alternates else 0
        return n + (1 if self.own_weight > 0 and self.own_index() is None else 0)

    def own_index(self) -> int | None:
        """Index in :meth:`members` of the environment itself, the unrotated member (no sun elevations), or
        None when there is none among the rotations (then :meth:`members` adds it last when
        :attr:`own_weight` > 0)."""
        if self.sun_elevations_deg:
            return None
        a = np.abs(self.angles())
        i = int(np.argmin(a))
        return i if a[i] <= OWN_ANGLE_DEG else None

    def prior(self, n_members: int) -> np.ndarray:
        """``(n_members,) float64``: each member's weight in the family criterion's mean of squared radiance
        differences, of mean 1, for the ``n_members`` of :meth:`members`: with ``K`` the family's own members
        (rotations and alternates) and ``e = own_weight``, each of them ``1``, and the environment itself
        ``1 + e`` (:meth:`own_index`) or ``e`` (the member :meth:`members` appended last), all over their
        mean. All ones when ``own_weight`` is 0."""
        n = int(n_members)
        e = float(self.own_weight)
        if e == 0.0:
            return np.ones(n)
        own, w = self.own_index(), np.ones(n)
        if own is None:  # appended last
            if n < 2:
                raise InputError(f"family prior: {n} members, expected the family's and the environment itself")
            w[-1] = e
        else:
            if own >= n:
                raise InputError(f"family prior: {n} members, fewer than the family's rotations "
                                 f"({int(self.rotations)})")
            w[own] += e
        return w * (n / w.sum())


def check_family(f: Family) -> Family:
    """``f`` if valid, else an InputError naming the field."""
    if isinstance(f.own_weight, bool) or not isinstance(f.own_weight, (int, float, np.floating, np.integer)) \
            or not (np.isfinite(f.own_weight) and 0 <= f.own_weight <= MAX_OWN_WEIGHT):
        raise InputError(f"family.own_weight: must be a count of members in [0, {MAX_OWN_WEIGHT:g}] (0: the members "
                         f"alone, 1: the environment once more), got {f.own_weight!r}")
    if isinstance(f.rotations, bool) or int(f.rotations) != f.rotations or not 1 <= int(f.rotations) <= MAX_ROTATIONS:
        raise InputError(f"family.rotations: must be a whole count in 1 .. {MAX_ROTATIONS}, got {f.rotations!r}")
    if not (np.isfinite(f.window_deg) and 0 <= f.window_deg <= 180):
        raise InputError(f"family.window_deg: must be in [0, 180] degrees, got {f.window_deg!r}")
    for e in f.sun_elevations_deg:
        if not (np.isfinite(e) and -90 <= e <= 90):
            raise InputError(f"family.sun_elevations_deg: each must be in [-90, 90] degrees, got {e!r}")
    if f.weights not in get_args(FamilyWeights):
        raise InputError(f"family.weights: must be one of {', '.join(get_args(FamilyWeights))}, got {f.weights!r}")
    return f


@dataclass
class RefineConfig:
    """Settings of the subdivision of the receiver object."""

    method: Method = "adaptive"
    """"uniform" (N x N grid / midpoint levels) or "adaptive" (Eq. 4 red-green refinement)"""
    criterion: Criterion = "paper"
    """adaptive edge term: "paper" (Eq. 4, ||T_A - T_B||), "lighting" (|(T_A - T_B) . L| under the scene's
    lighting), "family" (RMS of (T_A - T_B) . L over the lighting family), "midpoint" (RMS over the family of
    (T_mid - (T_A + T_B) / 2) . L, transfer probed at the edge midpoints)"""
    priority: Priority = "auto"
    """how triangles are ranked: "eps" (Eq. 4's sum), "sqrt_area" (sqrt(area) x eps), "area_rms"
    (sqrt(area x mean squared edge term)), "screen" (sqrt(pixels in the scene camera's image) x eps: the mesh
    then depends on the camera); "auto": eps for paper (Eq. 4 exactly), screen for lighting, family and midpoint
    (:data:`AUTO_PRIORITY`)"""
    family: Family = Family()
    """the lighting family of the family and midpoint criteria"""
    vertices: int | None = None
    """budget: exact vertex count of the refined object (uniform: a square N^2 for a grid)"""
    threshold: float | None = None
    """threshold mode (the seed): refine until every eps <= threshold (or the vertex budget is reached); for the
    family and midpoint criteria, eps of the weighted edge terms (``family.weights = "relative"``, or an
    :attr:`Family.own_weight` above 0: :meth:`Family.prior`)"""
    alpha: float = 0.0
    """Eq. 4 constant: eps is divided by 1 + alpha * angle(n_A, normalize(n_A + n_B + n_C)) (radians)"""
    base_vertices: int = 21
    """adaptive base grid N x N for a grid object. 21 nests in the uniform grids 41, 81, 161 (one red level
    of 21 x 21 is exactly 41 x 41, so adaptive-1681 could reproduce uniform-41) and leaves 3/4 of a 1,681
    budget to adapt. Measured on the default scene (R=16, k=200, image RMSE on the ground against uniform
    161 x 161): lighting criterion 0.012 with base 21 against 0.086 with base 11 (uniform 41 x 41: 0.090);
    the 0.2 spacing of 11 x 11 misses the thin end of the sun's shadow, which no vertex criterion can see"""
    split: Split = "red_green"
    """how an adaptive pass refines: "red_green" (the paper's 1-to-4 splits of the ranked triangles, with 1-to-2
    closure), "edge" (each of the ranked edges split at its midpoint, cutting the triangles beside it in two:
    triangles long along a shadow boundary and short across it, one vertex a split; angles not bounded;
    budget mode with alpha 0: :mod:`prt.refine.edgesplit`)"""
    edge_min_angle_deg: float = 0.0
    """split "edge" only: an edge whose split would make a triangle angle below this (degrees, in [0, 30)) is
    not split; 0: no bound (the smallest angle is in the stats)"""
    min_edge: float = 0.0
    """adaptive: the shortest half an edge split may leave, in scene units: an edge is split only when its halves
    are at least this long (split edge: and the new edges across its faces at least half of it,
    prt.refine.edgesplit.MIN_EDGE_CROSS), a red-green leaf refined only when the halves of all its edges are (the
    closure that keeps the mesh 1-irregular may still refine a neighbouring leaf, and green faces cut shorter
    edges, on meshes whose leaves are not similar); 0: no floor. A budget the floor leaves unspent stops early
    (stats ``stop``: "min_edge"); a floor takes more passes (raise max_passes if ``stop`` says "max_passes").
    With a uniform mesh's spacing here and a base grid whose spacing is that times a power of two, edge splits
    reach that mesh's spacing along the edges they split, and no finer (docs/criteria.md)"""
    flip: bool = False
    """split "edge" only: after the last pass, flip every interior edge whose quad's other diagonal has the smaller
    criterion term, in rounds until none is left (:func:`prt.refine.edgesplit.flip_pass`: a data-dependent
    triangulation of the refined vertices; no vertex is added or moved, no ray traced; only nearly flat quads,
    :data:`prt.refine.edgesplit.FLIP_MAX_DIHEDRAL_DEG`, and no angle below
    :data:`prt.refine.edgesplit.FLIP_MIN_ANGLE_DEG` or ``edge_min_angle_deg``). Under a lighting family the
    diagonals then run along the shadow boundaries rather than across them (docs/criteria.md)"""
    growth: float = 0.5
    """budget mode: a pass adds at most this fraction of the current vertex count"""
    band: bool = True
    """budget mode, area-weighted priorities (:data:`PASS_BAND`): a pass refines only the leaves whose priority
    is at least the bound on the priority of the best leaf's children, so that it takes what one-split-at-a-time
    refinement would take before any of those children (:func:`prt.refine.adaptive.in_band`). False: the pass
    takes the longest prefix that ``growth`` allows"""
    max_vertices: int = 200_000
    """threshold mode without a budget: stop at this many vertices"""
    max_passes: int = 100
    """stop after this many passes (edge splits take several times red-green's passes: about 20 to 1,681 and 68
    to 60,000 vertices on the default scene; raise it for larger budgets; the stats' ``stop`` says why)"""

    @classmethod
    def for_scene(cls, scene, base: "RefineConfig | None" = None) -> "RefineConfig":
        """``base`` (default: the defaults) with the scene file's ``[refine]`` table applied."""
        import dataclasses

        base = base if base is not None else cls()
        given = dict(getattr(scene, "refine", None) or {})
        if "family" in given:
            given["family"] = dataclasses.replace(base.family, **given["family"])
        return dataclasses.replace(base, **given)


@dataclass
class RefineResult:
    scene: Scene
    """scene with the refined object replaced"""
    index: int
    """which object was refined"""
    transfer: Transfer
    """transfer of the refined object's vertices (rows = its vertices, in order)"""
    stats: dict = field(default_factory=dict)
    """passes, vertices, triangles, rays, transfer_s (its rays included), bookkeeping_s, total_s, min_angle_deg, eps_max,
    view_rays (the screen priority's rays from the camera, in caster_rays, not in rays), ...
    (of all refined objects together). total_s is the refinement's work: after a budget, max_vertices or
    max_passes stop the final mesh's eps (eps_max) are evaluated after the clock stops, as reporting, and
    rank no face (view_rays counts the camera rays of the passes' rankings only); the midpoint criterion's
    are evaluated before it stops (they probe new midpoints: rays, counted). A threshold or stalled stop
    is decided on the final mesh's eps, inside the clock."""
    indices: tuple = ()
    """every object refined (one budget): ``index`` is the first"""
    transfers: tuple = ()
    """the transfer of each object of ``indices``, in order (``transfer`` is the first)"""


def resolved_priority(cfg: RefineConfig) -> str:
    """The priority ``cfg`` ranks by ("auto" resolved per criterion, :data:`AUTO_PRIORITY`)."""
    p = check_choice("priority", cfg.priority, Priority)
    return AUTO_PRIORITY[cfg.criterion] if p == "auto" else p


def _check(cfg: RefineConfig):
    check_choice("method", cfg.method, Method)
    check_choice("criterion", cfg.criterion, Criterion)
    check_choice("priority", cfg.priority, Priority)
    check_choice("split", cfg.split, Split)
    check_family(cfg.family)
    if cfg.vertices is not None and int(cfg.vertices) < 1:
        raise InputError(f"vertices: must be a positive count, got {cfg.vertices}")
    if cfg.threshold is not None and not (cfg.threshold >= 0 and np.isfinite(cfg.threshold)):
        raise InputError(f"threshold: must be a finite number >= 0, got {cfg.threshold}")
    if not (0 < cfg.growth):
        raise InputError(f"growth: must be > 0, got {cfg.growth}")
    _crit.combine(np.zeros(0), np.zeros((0, 3), np.int64), np.zeros((0, 3)), cfg.alpha)  # validates alpha
    a = cfg.edge_min_angle_deg
    if isinstance(a, bool) or not isinstance(a, (int, float, np.integer, np.floating)) or not (0 <= a < 30):
        raise InputError(f"edge_min_angle_deg: must be a number in [0, 30) degrees (a midpoint split of an "
                         f"equilateral triangle makes 30), got {a!r}")
    e = cfg.min_edge
    if isinstance(e, bool) or not isinstance(e, (int, float, np.integer, np.floating)) or not (0 <= e < np.inf):
        raise InputError(f"min_edge: must be a finite length >= 0 in scene units (0: no floor), got {e!r}")
    if cfg.method == "adaptive" and cfg.split == "edge":
        from prt.refine.edgesplit import check_edge_config

        check_edge_config(cfg)
    elif cfg.method == "adaptive" and cfg.edge_min_angle_deg != 0:
        raise InputError(f"edge_min_angle_deg: applies to split edge only (got {cfg.edge_min_angle_deg!r} with split "
                         f"{cfg.split}); set split edge or leave it out")
    if not isinstance(cfg.flip, (bool, np.bool_)):
        raise InputError(f"flip: must be true or false, got {cfg.flip!r}")
    if cfg.method == "adaptive" and cfg.flip and cfg.split != "edge":
        raise InputError(f"flip: applies to split edge only (got split {cfg.split}); set split edge or leave it out")
    if cfg.method == "adaptive" and cfg.flip and cfg.criterion == "midpoint":
        raise InputError("flip: not with the midpoint criterion, which probes the midpoint of every edge of the mesh "
                         "(each flipped diagonal would be probed anew, with rays); use criterion family")
