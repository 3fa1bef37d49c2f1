"""The numba kernels of ``touch``: where a closing pad first touches the object's surface samples.

``first_touch`` and ``exit_depths`` scan every candidate point for every hand. ``pinch`` answers the three calls
of an anchored pinch (the far pad's start, its touch, the anchor pad's touch) at once for hands that close along
one line (a sampled point's Θ turns about the normal; a re-aimed hand on its own), with the same bits: one
candidate set for the three, ordered coarsely by depth (``BUCKET``), so a pad stops walking where no nearer touch
can be; each pad's hand walks its buckets once, branch-free over the points of a bucket, keeping the points that
may touch with the first as it goes. ``touch`` calls ``first_touch`` for open hands and ``pinch`` for pinches;
``exit_depths`` is the full scan that ``pinch``'s far-pad start is tested against (not compiled at start-up:
nothing in a service call runs it).

Why: these scans were a fifth of a service call's grasp generation; most of it was reading the same few
thousand points three times and sorting them for every hand.
"""

from __future__ import annotations

import numpy as np

from .jit import njit

TOUCH_DEPTH = 0.001  # m: a rubber pad pressed this far touches every point this close to its first touch
BUCKET = 0.0005  # m of depth per bucket of ``pinch``'s walk along the shared closing line
MAX_BUCKETS = 4096  # a longer line gets wider buckets


@njit(cache=True, nogil=True, error_model="numpy")
def one_line(axis: np.ndarray) -> bool:
    """Whether R closing axes (R, 3) are one (within 1e-9, summed over components): a point's Θ turns."""
    for r in range(1, axis.shape[0]):
        d = abs(axis[r, 0] - axis[0, 0]) + abs(axis[r, 1] - axis[0, 1]) + abs(axis[r, 2] - axis[0, 2])
        if not d < 1e-9:
            return False
    return True


@njit(cache=True, nogil=True, error_model="numpy")
def _reach(rect: np.ndarray) -> float:
    """How far off the closing line a point inside the pad rectangle (x0, x1, z0, z1) can be."""
    return np.hypot(max(abs(rect[0]), abs(rect[1])), max(abs(rect[2]), abs(rect[3])))


@njit(cache=True, nogil=True, error_model="numpy")
def candidates(points: np.ndarray, origin: np.ndarray, axis: np.ndarray, radius: float, lo: float, hi: float
               ) -> tuple[np.ndarray, np.ndarray]:
    """The points (relative to ``origin``) and their indices that some pad of R hands can meet: within ``radius``
    of the closing line and at a depth in [lo, hi] along it. Where all R lines are one (a point's Θ turns about
    the normal), that cylinder; else the sphere around ``origin`` that holds every line's cylinder."""
    r_count, p_count = axis.shape[0], points.shape[0]
    shared = one_line(axis)
    ball = radius * radius + max(lo * lo, hi * hi)
    rel = np.empty((p_count, 3))
    idx = np.empty(p_count, dtype=np.int64)
    n = 0
    for p in range(p_count):
        dx, dy, dz = points[p, 0] - origin[0], points[p, 1] - origin[1], points[p, 2] - origin[2]
        d2 = dx * dx + dy * dy + dz * dz
        if shared and r_count > 0:
            s = dx * axis[0, 0] + dy * axis[0, 1] + dz * axis[0, 2]
            keep = lo <= s <= hi and d2 - s * s <= radius * radius
        else:
            keep = d2 <= ball
        if keep:
            rel[n, 0], rel[n, 1], rel[n, 2] = dx, dy, dz
            idx[n] = p
            n += 1
    return rel[:n], idx[:n]


@njit(cache=True, nogil=True, error_model="numpy")
def _travel_range(begin: np.ndarray, sign: float, travel: float) -> tuple[float, float]:
    """The depths a pad starting at ``begin`` (R,) and moving ``sign`` along the axis can travel through, over
    all hands (a point farther out would close the hand wider than its opening)."""
    lo, hi = np.inf, -np.inf
    for r in range(begin.shape[0]):
        if np.isfinite(begin[r]):
            lo, hi = min(lo, begin[r]), max(hi, begin[r])
    if sign > 0.0:
        hi += travel
    else:
        lo -= travel
    return lo, hi


@njit(cache=True, nogil=True, error_model="numpy")
def _met(rel: np.ndarray, p: int, sign: float, axis: np.ndarray, x: np.ndarray, z: np.ndarray, rect: np.ndarray
         ) -> tuple[float, bool]:
    """Candidate p's travel ``sign * depth`` along one hand's ``axis`` (3,), and whether it lies inside the pad
    rectangle (x0, x1, z0, z1) of that hand's finger frame (x, z (3,))."""
    px, py, pz = rel[p, 0], rel[p, 1], rel[p, 2]
    t = sign * (px * axis[0] + py * axis[1] + pz * axis[2])
    u = px * x[0] + py * x[1] + pz * x[2]
    w = px * z[0] + py * z[1] + pz * z[2]
    return t, rect[0] <= u <= rect[1] and rect[2] <= w <= rect[3]


@njit(cache=True, nogil=True, error_model="numpy")
def first_touch(points: np.ndarray, nrm: np.ndarray, origin: np.ndarray, axis: np.ndarray, x: np.ndarray,
                z: np.ndarray, rect: np.ndarray, begin: np.ndarray, sign: float, anchored: bool, travel: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per hand r: the smallest travel ``sign * depth`` (depth along ``axis[r]`` from ``origin``) of a point
    (P, 3) inside the pad rectangle (x0, x1, z0, z1) and ahead of ``begin[r]`` (the anchor at depth 0 competes
    when ``anchored``, a pad travelling at most ``travel``); the touching point nearest the pad's centre line (-1:
    none) and the sum of the touching points' normals."""
    r_count = axis.shape[0]
    lo, hi = _travel_range(begin, sign, travel)
    rel, idx = candidates(points, origin, axis, _reach(rect), lo, hi)
    p_count = rel.shape[0]
    first = np.full(r_count, np.inf)
    pick = np.full(r_count, -1, dtype=np.int64)
    normal = np.zeros((r_count, 3))
    touching = np.empty(p_count, dtype=np.int64)
    for r in range(r_count):
        best = np.inf
        if anchored and -sign * begin[r] >= 0.0:
            best = 0.0
        for p in range(p_count):  # the first point met
            t, inside = _met(rel, p, sign, axis[r], x[r], z[r], rect)
            if inside and sign * begin[r] <= t < best:
                best = t
        first[r] = best
        if not np.isfinite(best):
            continue
        m = 0
        for p in range(p_count):  # the points touching with it
            t, inside = _met(rel, p, sign, axis[r], x[r], z[r], rect)
            if inside and sign * begin[r] <= t <= best + TOUCH_DEPTH:
                touching[m] = p
                m += 1
        pick[r] = _press(rel, idx, nrm, touching[:m], x[r], z[r], normal[r])
    return first, pick, normal


@njit(cache=True, nogil=True, error_model="numpy")
def _press(rel: np.ndarray, idx: np.ndarray, nrm: np.ndarray, hits: np.ndarray, x: np.ndarray, z: np.ndarray,
           normal: np.ndarray) -> int:
    """One pad pressed onto the candidates ``hits`` (positions in ``rel``, in candidate order): their normals are
    summed into ``normal`` (3,), in that order; returns the index of the one nearest the pad's centre line."""
    off_best, pick = np.inf, -1
    for k in range(hits.shape[0]):
        p = hits[k]
        px, py, pz = rel[p, 0], rel[p, 1], rel[p, 2]
        u = px * x[0] + py * x[1] + pz * x[2]
        w = px * z[0] + py * z[1] + pz * z[2]
        normal[0] += nrm[idx[p], 0]
        normal[1] += nrm[idx[p], 1]
        normal[2] += nrm[idx[p], 2]
        if u * u + w * w < off_best:
            off_best = u * u + w * w
            pick = idx[p]
    return pick


@njit(cache=True, nogil=True, error_model="numpy")
def exit_depths(points: np.ndarray, nrm: np.ndarray, origin: np.ndarray, axis: np.ndarray, x: np.ndarray,
                z: np.ndarray, rect: np.ndarray, gap: float, limit: float) -> np.ndarray:
    """Per hand r: the depth (along ``axis[r]`` from ``origin``, in (0, ``limit``]) of the first point inside the pad
    rectangle where the object is left (its normal faces +axis) with ``gap`` of free space after it: where the far
    pad of a tight pinch touches (a mug's rim from inside, a box's far face). inf where there is none. Points at
    the same depth are taken in the order of their index."""
    r_count = axis.shape[0]
    out = np.full(r_count, np.inf)
    rel, idx = candidates(points, origin, axis, _reach(rect), TOUCH_DEPTH, limit + gap)
    depth = np.empty(rel.shape[0])
    facing = np.empty(rel.shape[0])
    keep = np.ones(rel.shape[0], dtype=np.bool_)
    for r in range(r_count):
        out[r] = _exit_scan(rel, idx, keep, nrm, axis[r], x[r], z[r], rect, gap, limit, depth, facing)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _exit_scan(rel: np.ndarray, idx: np.ndarray, keep: np.ndarray, nrm: np.ndarray, axis: np.ndarray,
               x: np.ndarray, z: np.ndarray, rect: np.ndarray, gap: float, limit: float, depth: np.ndarray,
               facing: np.ndarray) -> float:
    """``exit_depths`` of one hand (its axis, x and z (3,)) over the candidates ``rel`` (n, 3) that ``keep`` (n,)
    marks: the points inside the pad sorted by depth (ties in candidate order), walked to the first exit.
    ``depth``, ``facing`` (n,): scratch."""
    n = 0
    for p in range(rel.shape[0]):
        if not keep[p]:
            continue
        dx, dy, dz = rel[p, 0], rel[p, 1], rel[p, 2]
        s = dx * axis[0] + dy * axis[1] + dz * axis[2]
        if s <= TOUCH_DEPTH or s > limit + gap:
            continue
        u = dx * x[0] + dy * x[1] + dz * x[2]
        w = dx * z[0] + dy * z[1] + dz * z[2]
        if rect[0] <= u <= rect[1] and rect[2] <= w <= rect[3]:
            q = idx[p]
            depth[n] = s
            facing[n] = nrm[q, 0] * axis[0] + nrm[q, 1] * axis[1] + nrm[q, 2] * axis[2]
            n += 1
    ranked = np.argsort(depth[:n], kind="mergesort")
    for k in range(n):
        s = depth[ranked[k]]
        if s > limit:
            break
        if facing[ranked[k]] > 0.0 and (k == n - 1 or depth[ranked[k + 1]] - s >= gap):
            return s
    return np.inf


@njit(cache=True, nogil=True, error_model="numpy")
def _exit_by_index(rel: np.ndarray, idx: np.ndarray, keep: np.ndarray, nrm: np.ndarray, axis: np.ndarray,
                   x: np.ndarray, z: np.ndarray, rect: np.ndarray, gap: float, limit: float) -> float:
    """``_exit_scan`` of a line's candidates put back in candidate order (the rare hand the walk cannot decide)."""
    back = np.argsort(idx)
    n = rel.shape[0]
    return _exit_scan(rel[back], idx[back], keep[back], nrm, axis, x, z, rect, gap, limit, np.empty(n), np.empty(n))


# -- one closing line, three calls ---------------------------------------------------------------------------------

@njit(cache=True, nogil=True, error_model="numpy")
def _line(points: np.ndarray, origin: np.ndarray, axis: np.ndarray, radius: float, reach: float, x0: np.ndarray,
          z: np.ndarray, rects: np.ndarray):
    """The candidates of hands closing along ``axis[0]`` through ``origin``: within ``radius`` of the line and
    ``reach`` of ``origin`` along it, in buckets of their depth s ``BUCKET`` apart (a counting sort, each bucket in
    candidate order, that is by point index). Returns rel (n, 3), idx (n,), s and the squared distance d2 (n,)
    as ``candidates`` computes them, in that order; the bucket starts (B + 1,), each bucket's smallest and
    largest s (B,; inf and -inf when empty), the smallest s from bucket b on and the largest up to b (B,), the
    width, and the largest coordinate.

    A single hand (R = 1: a re-aimed pinch) keeps only the points inside one of its pads' rectangles (``rects``
    (2, 4); pad 0's x ``x0[0]``, pad 1's mirrored; ``z[0]``), tested with the walks' arithmetic, since a walk
    takes no point outside its pad: on a small object most of the cylinder around the line is outside both."""
    p_count = points.shape[0]
    rel = np.empty((p_count, 3))
    idx = np.empty(p_count, dtype=np.int64)
    s_all = np.empty(p_count)
    d2_all = np.empty(p_count)
    n = 0
    big = 0.0
    # a single hand: its pads' rectangles (pad 0's x, pad 1's mirrored: u negated, which is exact), as scalars
    single = axis.shape[0] == 1
    xx = xy = xz = zx = zy = zz = 0.0
    if single:
        xx, xy, xz, zx, zy, zz = x0[0, 0], x0[0, 1], x0[0, 2], z[0, 0], z[0, 1], z[0, 2]
    a0, a1, a2, a3 = rects[0, 0], rects[0, 1], rects[0, 2], rects[0, 3]
    b0, b1, b2, b3 = rects[1, 0], rects[1, 1], rects[1, 2], rects[1, 3]
    for p in range(p_count):
        dx, dy, dz = points[p, 0] - origin[0], points[p, 1] - origin[1], points[p, 2] - origin[2]
        d2 = dx * dx + dy * dy + dz * dz
        s = dx * axis[0, 0] + dy * axis[0, 1] + dz * axis[0, 2]
        if single:  # inside neither pad: no walk takes it
            u = dx * xx + dy * xy + dz * xz
            w = dx * zx + dy * zy + dz * zz
            if not ((a0 <= u <= a1 and a2 <= w <= a3) or (b0 <= -u <= b1 and b2 <= w <= b3)):
                continue
        if -reach <= s <= reach and d2 - s * s <= radius * radius:
            rel[n, 0], rel[n, 1], rel[n, 2] = dx, dy, dz
            idx[n], s_all[n], d2_all[n] = p, s, d2
            big = max(big, abs(dx), abs(dy), abs(dz))
            n += 1
    s_all = s_all[:n]

    # count per bucket (its index is monotone in s), then place the candidates in bucket order
    width = max(BUCKET, 2.0 * reach / MAX_BUCKETS)
    b_count = int(2.0 * reach / width) + 1
    bucket = np.empty(n, dtype=np.int64)
    starts = np.zeros(b_count + 1, dtype=np.int64)
    for p in range(n):
        bucket[p] = min(b_count - 1, max(0, int((s_all[p] + reach) / width)))
        starts[bucket[p] + 1] += 1
    for b in range(b_count):
        starts[b + 1] += starts[b]
    order = np.empty(n, dtype=np.int64)
    fill = starts[:-1].copy()
    lows = np.full(b_count, np.inf)
    highs = np.full(b_count, -np.inf)
    for p in range(n):
        b = bucket[p]
        order[fill[b]] = p
        fill[b] += 1
        lows[b], highs[b] = min(lows[b], s_all[p]), max(highs[b], s_all[p])

    # the nearest depth still ahead, walking either way
    up = np.full(b_count, np.inf)
    down = np.full(b_count, -np.inf)
    for b in range(b_count - 1, -1, -1):
        up[b] = min(lows[b], up[b + 1] if b + 1 < b_count else np.inf)
    for b in range(b_count):
        down[b] = max(highs[b], down[b - 1] if b > 0 else -np.inf)
    return rel[order], idx[order], s_all[order], d2_all[order], starts, lows, highs, up, down, width, big


@njit(cache=True, nogil=True, error_model="numpy")
def _slack(axis: np.ndarray, r: int, big: float) -> float:
    """The most hand r's own depth of a candidate can differ from its depth along ``axis[0]``: the largest
    coordinate times how far the axes are apart, and rounding."""
    d = abs(axis[r, 0] - axis[0, 0]) + abs(axis[r, 1] - axis[0, 1]) + abs(axis[r, 2] - axis[0, 2])
    return big * (d + 1e-12) + 1e-12


@njit(cache=True, nogil=True, error_model="numpy")
def _bucket_at(i: int, b_count: int, sign: float) -> int:
    """The i-th bucket walking ``sign`` along the axis."""
    return i if sign > 0.0 else b_count - 1 - i


@njit(cache=True, nogil=True, error_model="numpy")
def _ahead(b: int, sign: float, up: np.ndarray, down: np.ndarray) -> float:
    """The smallest ``sign * s`` from bucket b on, walking ``sign`` along the axis."""
    return up[b] if sign > 0.0 else -down[b]


@njit(cache=True, nogil=True, error_model="numpy")
def _deepest(b: int, sign: float, lows: np.ndarray, highs: np.ndarray) -> float:
    """The largest ``sign * s`` in bucket b."""
    return highs[b] if sign > 0.0 else -lows[b]


@njit(cache=True, nogil=True, error_model="numpy")
def _first_touch_on(line, nrm: np.ndarray, axis: np.ndarray, x: np.ndarray, z: np.ndarray, rect: np.ndarray,
                    begin: np.ndarray, sign: float, anchored: bool, travel: float
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``first_touch`` on a ``_line`` that holds its candidates, the same bits: its own candidates are the line's
    that ``candidates`` would keep; the buckets are walked nearest first, once per hand: every point inside the
    pad within ``TOUCH_DEPTH`` of the nearest met so far is kept with its travel, and the walk stops at the first
    bucket that cannot hold a point within ``TOUCH_DEPTH`` of the nearest; the kept points within it of the
    nearest are summed in candidate order, as the scan sums them."""
    rel, idx, s_all, d2_all, starts, lows, highs, up, down, _, big = line
    r_count, n, b_count = axis.shape[0], rel.shape[0], lows.shape[0]
    lo, hi = _travel_range(begin, sign, travel)
    radius = _reach(rect)
    rr = radius * radius
    first = np.full(r_count, np.inf)
    pick = np.full(r_count, -1, dtype=np.int64)
    normal = np.zeros((r_count, 3))
    kept = np.empty(n + 1, dtype=np.int64)  # + 1: the slot the last point is written to when it is not kept
    kept_t = np.empty(n + 1)
    r0, r1, r2, r3 = rect[0], rect[1], rect[2], rect[3]
    for r in range(r_count):
        floor, e = sign * begin[r], _slack(axis, r, big)
        best = np.inf
        if anchored and -sign * begin[r] >= 0.0:
            best = 0.0

        # one walk: no bucket from where the depth ahead passes best + TOUCH_DEPTH (less the slack) holds a point
        # that is met first or touches with the first; a point kept while best was larger is filtered below
        ax, ay, az = sign * axis[r, 0], sign * axis[r, 1], sign * axis[r, 2]
        xx, xy, xz = x[r, 0], x[r, 1], x[r, 2]
        zx, zy, zz = z[r, 0], z[r, 1], z[r, 2]
        m = 0
        for i in range(b_count):
            b = _bucket_at(i, b_count, sign)
            if _ahead(b, sign, up, down) - e > best + TOUCH_DEPTH:
                break
            if _deepest(b, sign, lows, highs) + e < floor:
                continue
            for p in range(starts[b], starts[b + 1]):  # without branches: every point is written, the kept counted
                dx, dy, dz = rel[p, 0], rel[p, 1], rel[p, 2]
                t = dx * ax + dy * ay + dz * az
                u = dx * xx + dy * xy + dz * xz
                w = dx * zx + dy * zy + dz * zz
                own = (lo <= s_all[p]) & (s_all[p] <= hi) & (d2_all[p] - s_all[p] * s_all[p] <= rr)  # first_touch's
                keep = (own & (r0 <= u) & (u <= r1) & (r2 <= w) & (w <= r3) & (floor <= t)
                        & (t <= best + TOUCH_DEPTH))
                kept[m], kept_t[m] = p, t
                m += keep
                best = min(best, t) if keep else best
        first[r] = best
        if not np.isfinite(best):
            continue

        # the points touching with the first, their normals and the one nearest the centre line in candidate order
        c = 0
        for k in range(m):
            if kept_t[k] <= best + TOUCH_DEPTH:
                kept[c] = kept[k]
                c += 1
        hits = kept[:c][np.argsort(idx[kept[:c]])]  # in candidate order
        pick[r] = _press(rel, idx, nrm, hits, x[r], z[r], normal[r])
    return first, pick, normal


@njit(cache=True, nogil=True, error_model="numpy")
def _exit_takes(s: float, d2: float, sign: float, rr: float, deepest: float) -> bool:
    """Whether ``exit_depths`` along ``sign * axis`` takes a ``_line`` candidate at depth s and squared distance
    d2 (its depth there is sign * s; within the pad's reach, squared ``rr``); without branches."""
    t = sign * s
    return (t >= TOUCH_DEPTH) & (t <= deepest) & (d2 - t * t <= rr)


@njit(cache=True, nogil=True, error_model="numpy")
def _exit_own(line, sign: float, rr: float, deepest: float) -> np.ndarray:
    """``_exit_takes`` of every candidate of a ``_line`` (n,): for the full scan."""
    s_all, d2_all = line[2], line[3]
    own = np.empty(s_all.shape[0], dtype=np.bool_)
    for p in range(s_all.shape[0]):
        own[p] = _exit_takes(s_all[p], d2_all[p], sign, rr, deepest)
    return own


@njit(cache=True, nogil=True, error_model="numpy")
def _exit_depths_on(line, nrm: np.ndarray, axis: np.ndarray, sign: float, x: np.ndarray, z: np.ndarray,
                    rect: np.ndarray, gap: float, limit: float) -> np.ndarray:
    """``exit_depths`` along ``sign * axis`` on a ``_line`` that holds its candidates, the same bits, walking
    the buckets nearest first instead of sorting every point. A bucket is narrower than ``gap``, so only its
    deepest point (ties: the last candidate) can be an exit, and the point after it is the next bucket's
    shallowest: two extremes per bucket, and most hands stop after a few buckets. A hand whose buckets interleave
    by rounding, or whose decision is within rounding of ``gap``, takes the full scan (``_exit_scan``)."""
    rel, idx, s_all, d2_all, starts, lows, highs, up, down, width, big = line
    r_count, b_count = axis.shape[0], lows.shape[0]
    out = np.full(r_count, np.inf)
    radius = _reach(rect)
    rr = radius * radius
    deepest = limit + gap
    r0, r1, r2, r3 = rect[0], rect[1], rect[2], rect[3]
    for r in range(r_count):
        ax, ay, az = sign * axis[r, 0], sign * axis[r, 1], sign * axis[r, 2]
        xx, xy, xz = x[r, 0], x[r, 1], x[r, 2]
        zx, zy, zz = z[r, 0], z[r, 1], z[r, 2]
        e = _slack(axis, r, big)
        if not gap > 2.0 * (width + 2.0 * e):  # a bucket could hold an exit and the point after it
            out[r] = _exit_by_index(rel, idx, _exit_own(line, sign, rr, deepest), nrm, np.array([ax, ay, az]), x[r],
                                    z[r], rect, gap, limit)
            continue
        held = False  # the last non-empty bucket's deepest point, waiting for the point after it
        held_s, held_p, held_f = 0.0, 0, 0.0  # its depth, point index and facing
        decided = full = False
        for i in range(b_count):
            b = _bucket_at(i, b_count, sign)
            ahead = _ahead(b, sign, up, down) - e
            if ahead > limit + gap:
                break  # nothing deeper counts
            if held and ahead - held_s > gap + 4.0 * e:  # whatever follows is farther than the gap
                if held_f > 0.0:
                    out[r], decided = held_s, True
                    break
                held = False
            if _deepest(b, sign, lows, highs) + e <= TOUCH_DEPTH:
                continue

            # the bucket's shallowest and deepest points inside the pad (its members ascend by index: ties go to
            # the lower and the higher index); one pass without branches
            lo_s, lo_q = np.inf, -1
            hi_s, hi_q = -np.inf, -1
            for q in range(starts[b], starts[b + 1]):
                dx, dy, dz = rel[q, 0], rel[q, 1], rel[q, 2]
                s = dx * ax + dy * ay + dz * az
                u = dx * xx + dy * xy + dz * xz
                w = dx * zx + dy * zy + dz * zz
                own = _exit_takes(s_all[q], d2_all[q], sign, rr, deepest)
                inside = own & (s > TOUCH_DEPTH) & (s <= deepest) & (r0 <= u) & (u <= r1) & (r2 <= w) & (w <= r3)
                lower = inside & (s < lo_s)
                higher = inside & (s >= hi_s)
                lo_s, lo_q = (s, q) if lower else (lo_s, lo_q)
                hi_s, hi_q = (s, q) if higher else (hi_s, hi_q)
            if lo_q < 0:
                continue
            lo_p, hi_p = idx[lo_q], idx[hi_q]
            hi_f = nrm[hi_p, 0] * ax + nrm[hi_p, 1] * ay + nrm[hi_p, 2] * az

            # the held point is followed by this bucket's shallowest: an exit where the gap after it is free
            if held:
                if not (held_s < lo_s or (held_s == lo_s and held_p < lo_p)) or abs(lo_s - held_s - gap) <= 4.0 * e:
                    full = True  # interleaved by rounding, or too close to call
                    break
                if held_f > 0.0 and lo_s - held_s >= gap:
                    out[r], decided = held_s, True
                    break
            held, held_s, held_p, held_f = True, hi_s, hi_p, hi_f
            if hi_s > limit:
                held = False
                break  # the walk ends at the first point deeper than the limit
        if full:
            out[r] = _exit_by_index(rel, idx, _exit_own(line, sign, rr, deepest), nrm, np.array([ax, ay, az]), x[r],
                                    z[r], rect, gap, limit)
        elif not decided and held and held_f > 0.0:  # nothing follows the last point
            out[r] = held_s
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def pinch(points: np.ndarray, nrm: np.ndarray, origin: np.ndarray, axis: np.ndarray, x0: np.ndarray,
          z: np.ndarray, rects: np.ndarray, anchor: int, gap: float, limit: float, travel: float):
    """The kernels of an anchored pinch whose R hands close along one line (``one_line(axis)``), as
    ``touch.close_parallel`` calls them one after the other, the same bits: the far pad's start (``exit_depths``
    along its side of ``axis``), its ``first_touch`` from there, then the anchor pad's from just outside the
    anchor where the far pad touched. ``x0`` (R, 3): pad 0's x (pad 1's is mirrored); ``rects`` (2, 4).
    Returns exits (R,) and (first, pick, summed) of the far pad, then of the anchor pad."""
    far = 1 - anchor
    side = 1.0 if far == 1 else -1.0  # pad 1 starts on the +axis side
    far_sign, anchor_sign = (1.0, -1.0) if far == 0 else (-1.0, 1.0)  # pad 0 closes along +axis
    x_far = x0 if far == 0 else -x0
    x_anchor = -x0 if far == 0 else x0

    # one candidate set for all three: the reach holds the exit's range and both pads' travel
    reach = limit + gap + 2.0 * TOUCH_DEPTH + travel
    radius = max(_reach(rects[0]), _reach(rects[1]))
    line = _line(points, origin, axis, radius, reach, x0, z, rects)

    exits = _exit_depths_on(line, nrm, axis, side, x_far, z, rects[far], gap, limit)
    begin = np.empty(axis.shape[0])
    for r in range(axis.shape[0]):
        begin[r] = side * (exits[r] + 2 * TOUCH_DEPTH) if np.isfinite(exits[r]) else -side * np.inf
    far_touch = _first_touch_on(line, nrm, axis, x_far, z, rects[far], begin, far_sign, False, travel)
    for r in range(axis.shape[0]):  # the anchor pad closes where the far pad touched
        begin[r] = -side * gap if np.isfinite(far_touch[0][r]) else (np.inf if anchor == 0 else -np.inf)
    anchor_touch = _first_touch_on(line, nrm, axis, x_anchor, z, rects[anchor], begin, anchor_sign, True, travel)
    return exits, far_touch, anchor_touch


def compile_kernels() -> None:
    """JIT-compile (or load from numba's cache) the kernels now, not in the first service call."""
    one, unit = np.zeros((1, 3)), np.eye(3)[:1]
    rect = np.array([-0.01, 0.01, -0.01, 0.01])
    first_touch(one, unit, np.zeros(3), unit, unit, unit, rect, np.zeros(1), 1.0, True, 0.1)
    pinch(one, unit, np.zeros(3), unit, unit, unit, np.stack([rect, rect]), 0, 0.01, 0.1, 0.1)
