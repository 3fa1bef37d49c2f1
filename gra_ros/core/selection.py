"""End-effector selection (paper Sec. V-C): a report per end-effector on one target, and a ranking.

An end-effector with no graspable subsurface on the target is infeasible at once (no grasp is sampled);
the others get collision-free grasps (generated, or a candidate database pruned) and are ranked by feasible,
then valid grasp count, then graspable area.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from .analysis import AnalysisResult, ObjectResult
from .collision import SceneCollisionChecker
from .grasps import Grasp, GraspRun, PackedGrasps, Unclosed, generate_grasps, prune_database
from .mcg import EndEffector
from .motions import MotionLimits
from .scene import SceneSnapshot, boxes_overlap


@dataclass(frozen=True)
class EndEffectorReport:
    name: str
    feasible: bool
    reason: str
    graspable_area: float  # m^2
    surface_count: int
    valid_grasp_count: int
    computation_time: float  # s
    grasps: tuple[Grasp, ...] = ()


@dataclass(frozen=True)
class Selection:
    target_id: str
    reports: tuple[EndEffectorReport, ...]  # best first
    selected: str  # "" when none is feasible

    @property
    def grasps(self) -> tuple[Grasp, ...]:
        return self.reports[0].grasps if self.selected else ()


@dataclass(frozen=True, kw_only=True)
class ReportJob:
    """One end-effector's part of a selection (plain values, so it can be answered in another process):
    its result on the target, and how to look for grasps (generation with N, Theta and a seed, or the
    database ``candidates`` of this end-effector)."""

    target_id: str
    result: ObjectResult
    effector: EndEffector
    n_samples: int = 500
    theta: float = float(np.deg2rad(15.0))
    candidates: tuple[Grasp, ...] | PackedGrasps = ()
    database: bool = False  # the request gave candidates (maybe none for this end-effector): prune, never generate
    seed: int = 0
    normal_tolerance: float = float(np.deg2rad(20.0))
    limits: MotionLimits | None = field(default_factory=MotionLimits)
    keep: int = 0  # grasps kept in the report, best first (``valid_grasp_count`` counts all); 0: all


Reports = Callable[[list[ReportJob]], list[EndEffectorReport]]


def select_end_effector(
    scene: SceneSnapshot, analysis: AnalysisResult, target_id: str, effectors: Sequence[EndEffector], *,
    n_samples: int = 500, theta: float = np.deg2rad(15.0), candidates: Sequence[Grasp] | PackedGrasps = (),
    seed: int = 0,
    checker: SceneCollisionChecker | None = None, normal_tolerance: float = np.deg2rad(20.0),
    limits: MotionLimits | None = MotionLimits(), reports: Reports | None = None, keep: int = 0,
) -> Selection:
    """Sec. V-C for ``target_id``; ``candidates`` (object frame) switch from generation to database pruning.
    ``normal_tolerance``: delta for end-effectors whose file sets none (as in constraint satisfaction).
    ``limits``: the approach cone and the approach / retreat every returned grasp passes (None: the grasp only).
    ``reports``: answers the end-effectors that have subsurfaces (each independent of the others, with its own
    generator seeded by ``seed``; default: one after the other, here); the same answer wherever it runs.
    ``keep``: grasps kept per report, best first (a database of 15 000 valid grasps need not travel back whole);
    0: all."""
    out: list[EndEffectorReport | None] = []  # in the end-effectors' order (ties keep it)
    jobs: list[ReportJob] = []
    for effector in effectors:
        result = analysis.result(effector.name, target_id)
        if not result.subsurfaces:
            t0 = time.perf_counter()
            reason = no_subsurface_reason(scene, result, effector, normal_tolerance)
            out.append(EndEffectorReport(effector.name, False, reason, 0.0, 0, 0, time.perf_counter() - t0))
            continue
        out.append(None)
        jobs.append(ReportJob(
            target_id=target_id, result=result, effector=effector, n_samples=n_samples, theta=float(theta),
            candidates=candidates.for_effector(effector.name) if isinstance(candidates, PackedGrasps)
            else tuple(g for g in candidates if g.end_effector in ("", effector.name)),
            database=len(candidates) > 0, seed=seed, normal_tolerance=float(normal_tolerance), limits=limits,
            keep=keep))
    if jobs:
        if reports is None:
            checker = checker or SceneCollisionChecker(scene)
            answers = iter([effector_report(scene, job, checker) for job in jobs])
        else:
            answers = iter(reports(jobs))
        out = [r if r is not None else next(answers) for r in out]
    return ranked(target_id, out)


def ranked(target_id: str, reports: Sequence[EndEffectorReport]) -> Selection:
    """The selection of Sec. V-C: feasible first, then more valid grasps, then more graspable area."""
    order = sorted(reports, key=lambda r: (not r.feasible, -r.valid_grasp_count, -r.graspable_area))
    selected = order[0].name if order and order[0].feasible else ""
    return Selection(target_id, tuple(order), selected)


def effector_report(scene: SceneSnapshot, job: ReportJob, checker: SceneCollisionChecker) -> EndEffectorReport:
    """One end-effector with subsurfaces on the target: its collision-free grasps (generated, or the database
    pruned) and, when there are none, why."""
    t0 = time.perf_counter()
    result, effector, target = job.result, job.effector, scene.objects[job.target_id]
    area, count = result.graspable_area, len(result.subsurfaces)
    if job.database:
        candidates = job.candidates.grasps() if isinstance(job.candidates, PackedGrasps) else job.candidates
        run = prune_database(candidates, target, result, effector, checker, limits=job.limits)
        why = Counter(reason.value for _, reason in run.rejected)
        grasps = run.kept
        reason_none = (f"none of {len(job.candidates)} candidate grasps lies on a graspable subsurface and is "
                       f"collision-free ({', '.join(f'{n} {r}' for r, n in why.most_common()) or 'none given'})")
    else:
        rng = np.random.default_rng(job.seed)
        gen = generate_grasps(result, target, effector, checker, job.n_samples, job.theta, rng,
                              job.normal_tolerance, job.limits)
        grasps, reason_none = gen.grasps, no_grasp_reason(gen, count, job.target_id, job.limits, effector)
    feasible = len(grasps) > 0
    kept = tuple(grasps[:job.keep] if job.keep else grasps)
    return EndEffectorReport(effector.name, feasible, "" if feasible else reason_none, area, count, len(grasps),
                             time.perf_counter() - t0, kept)


def no_subsurface_reason(scene: SceneSnapshot, result: ObjectResult, effector: EndEffector,
                         normal_tolerance: float) -> str:
    """What stopped an end-effector before any grasp: no surface holds a contact, every surface is covered by
    nearby geometry (named), or no surfaces pair up within the MCG's distance and normal limits (and then what
    covered the surfaces pruning took away whole, which may have been the partners: in clutter, a neighbour 1 mm
    away)."""
    if result.surface_count == 0:
        sizes = " or ".join(f"{2000 * r:.0f} mm" for r in effector.footprints)
        return (f"no graspable subsurface: no surface of '{result.object_id}' holds a contact {sizes} across "
                f"(too small, too narrow or too curved)")
    by = _covering(scene, result, effector)
    width = f"within the contact width ({1000 * effector.contact_width:.0f} mm) by {by}"
    if not result.pruned:
        return f"no graspable subsurface: all {result.surface_count} surfaces are covered {width}"
    lo, hi = _opening(effector)
    delta = np.rad2deg(effector.tolerance(normal_tolerance))
    covered = result.surface_count - len(result.pruned)
    rest = f"; the other {covered} are covered {width}" if covered > 0 else ""
    return (f"no graspable subsurface: none of the {len(result.pruned)} unpruned surfaces has partners within the "
            f"end-effector's distance ({1000 * lo:.0f}-{1000 * hi:.0f} mm) and normal ({delta:.0f} deg) limits"
            f"{rest}")


def _opening(effector: EndEffector) -> tuple[float, float]:
    """The closest and the widest any two contacts of ``effector`` get (m), over its modes."""
    return (min(m.aperture_range[0] for m in effector.modes), max(m.aperture_range[1] for m in effector.modes))


def _covering(scene: SceneSnapshot, result: ObjectResult, effector: EndEffector) -> str:
    """The objects that may cover the target's surfaces: those whose bounds come within the contact width of its
    own, and the target itself (its own shape: a handle over a mug's side)."""
    target = scene.objects[result.object_id]
    near = [oid for oid, o in scene.objects.items()
            if oid != target.id and bool(boxes_overlap(target.bounds, o.bounds[None], effector.contact_width)[0])]
    return ", ".join([*near, f"'{target.id}' itself"]) if near else f"'{target.id}' itself (its own shape)"


def no_grasp_reason(run: GraspRun, count: int, target_id: str, limits: MotionLimits | None = None,
                    effector: EndEffector | None = None) -> str:
    """Why generation found nothing: no subsurface fits the approach limit, contacts that found no partner on the
    mesh (and why: ``Unclosed``, with ``effector``'s opening where the object is wider), what the hand hit at the
    grasp, and what it hit on the approach or the retreat."""
    if run.outside_limit:
        return (f"graspable subsurfaces exist ({count}), but none admits {(limits or MotionLimits()).describe()} "
                "(the request's approach limit)")

    def named(oid: str) -> str:
        return "the target itself" if oid == target_id else oid

    parts = []
    if run.unclosed:
        opens = "" if effector is None else f" ({1000 * _opening(effector)[1]:.0f} mm)"
        sized = (Unclosed.TOO_WIDE, Unclosed.NOTHING_MET)  # the opening says how wide is too wide
        why = ", ".join(f"{n} {reason}{opens if reason in sized else ''}" for reason, n in run.unclosed_by)
        parts.append(f"{run.unclosed} found no partner contact on the mesh" + (f": {why}" if why else ""))
    moving = sum(n for _, n in run.motion_failures)
    if run.blocked_by:
        hits = ", ".join(f"{named(oid)} ({n})" for oid, n in run.blocked_by)
        parts.append(f"{run.evaluated - run.unclosed - moving} collide: the hand hits {hits}")
    for stage, n in run.motion_failures:
        hits = ", ".join(f"{named(oid)} ({k})" for s, oid, k in run.motion_blocked_by if s == stage)
        what = "approach of the open hand" if stage == "approach" else "retreat with the object held"
        parts.append(f"{n} free at the grasp collide on the {what}" + (f": {hits}" if hits else ""))
    detail = f" ({'; '.join(parts)})" if parts else ""
    return (f"graspable subsurfaces exist ({count}), but none of {run.evaluated} sampled grasps is "
            f"collision-free{detail}")
