"""Convex-piece clipping on the cube-face charts: the hot path of ``simvis.visibility(method="exact")``.

Every input on a chart is convex: a box's projection and each occluder's (whole boxes, or the pieces of an
interpenetrating box that are entered first). So a target minus the union of its occluders is kept as a list of
disjoint convex pieces: removing one convex occluder from a convex piece splits it along the occluder's edge
lines into at most as many convex pieces as the occluder has edges (the part outside edge 1, the part inside
edge 1 but outside edge 2, ...); what is inside every edge is covered and dropped. Only half-plane clipping of
small convex polygons is needed, so the result is robust by construction: a clip can only remove what lies on
the occluder's side of its line, vertices within a tolerance of a line count as on it, and slivers cost nothing.
Areas go back on the sphere through signed Van Oosterom--Strackee fans over the pieces' 3D directions.

Polygons are stored padded: ``uv`` (K, MAXV, 2) chart vertices counter-clockwise, repeated last vertex after
the ``nv`` (K,) real ones (so plain ``min``/``max`` give bounds and triangle fans need no mask).
Compiled with numba (``cache=True``: the first call in a fresh environment compiles for a few seconds, later
processes load the cache).
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import NDArray

#: Vertices per stored polygon: a hexagonal silhouette clipped by the 4 sides of the chart square has at most
#: 10, the square clipped by the 9 planes of an interpenetration piece at most 13.
MAXV = 16

_JIT = {"cache": True, "nogil": True, "error_model": "numpy"}
#: Helpers only called from compiled code: no Python wrapper to build (a share of the compile time).
_INNER = {**_JIT, "no_cpython_wrapper": True, "no_cfunc_wrapper": True}


@njit(**_INNER)
def _shoelace(u, v, n):
    a = 0.0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        a += u[i] * v[j] - u[j] * v[i]
    return 0.5 * a


@njit(**_INNER)
def _clip(su, sv, n, a, b, c, eps, du, dv):
    """Part of the convex polygon ``(su, sv)[:n]`` where ``a u + b v + c >= 0`` into ``du, dv``; its count.

    Sutherland--Hodgman for one half-plane; a vertex within ``eps`` of the line counts as on it (kept, and no
    intersection is made next to it), so a polygon touching the line never yields a sliver.
    """
    m = 0
    if n == 0:
        return 0
    s0 = a * su[0] + b * sv[0] + c
    if abs(s0) <= eps:
        s0 = 0.0
    si = s0
    for i in range(n):
        j = i + 1 if i + 1 < n else 0
        if j == 0:
            sj = s0
        else:
            sj = a * su[j] + b * sv[j] + c
            if abs(sj) <= eps:
                sj = 0.0
        if si >= 0.0:
            du[m] = su[i]
            dv[m] = sv[i]
            m += 1
        if (si > 0.0 and sj < 0.0) or (si < 0.0 and sj > 0.0):
            t = si / (si - sj)
            du[m] = su[i] + t * (su[j] - su[i])
            dv[m] = sv[i] + t * (sv[j] - sv[i])
            m += 1
        si = sj
    return m


@njit(**_INNER)
def _tri(ax, ay, az, bx, by, bz, cx, cy, cz):
    """Signed solid angle of the spherical triangle (a, b, c), Van Oosterom & Strackee (1983)."""
    return _tri_n(ax, ay, az, bx, by, bz, cx, cy, cz, _norm(ax, ay, az), _norm(bx, by, bz), _norm(cx, cy, cz))


@njit(**_INNER)
def _norm(x, y, z):
    return np.sqrt(x * x + y * y + z * z)


@njit(**_INNER)
def _tri_n(ax, ay, az, bx, by, bz, cx, cy, cz, la, lb, lc):
    """``_tri`` given the vertices' norms (``_norm``): a fan shares them between its triangles."""
    num = ax * (by * cz - bz * cy) + ay * (bz * cx - bx * cz) + az * (bx * cy - by * cx)
    den = la * lb * lc + (ax * bx + ay * by + az * bz) * lc + (ax * cx + ay * cy + az * cz) * lb \
        + (bx * cx + by * cy + bz * cz) * la
    return 2.0 * np.arctan2(num, den)


@njit(**_INNER)
def _lifted_area(u, v, n, fr):
    """Unsigned solid angle of the convex chart polygon ``(u, v)[:n]`` on the face with frame ``fr`` (3, 3)."""
    if n < 3:
        return 0.0
    a0 = u[0] * fr[0, 0] + v[0] * fr[1, 0] + fr[2, 0]
    a1 = u[0] * fr[0, 1] + v[0] * fr[1, 1] + fr[2, 1]
    a2 = u[0] * fr[0, 2] + v[0] * fr[1, 2] + fr[2, 2]
    b0 = u[1] * fr[0, 0] + v[1] * fr[1, 0] + fr[2, 0]
    b1 = u[1] * fr[0, 1] + v[1] * fr[1, 1] + fr[2, 1]
    b2 = u[1] * fr[0, 2] + v[1] * fr[1, 2] + fr[2, 2]
    la, lb = _norm(a0, a1, a2), _norm(b0, b1, b2)
    total = 0.0
    for k in range(2, n):
        c0 = u[k] * fr[0, 0] + v[k] * fr[1, 0] + fr[2, 0]
        c1 = u[k] * fr[0, 1] + v[k] * fr[1, 1] + fr[2, 1]
        c2 = u[k] * fr[0, 2] + v[k] * fr[1, 2] + fr[2, 2]
        lc = _norm(c0, c1, c2)
        total += _tri_n(a0, a1, a2, b0, b1, b2, c0, c1, c2, la, lb, lc)
        b0, b1, b2, lb = c0, c1, c2, lc
    return abs(total)


@njit(**_INNER)
def _clip_square(planes, f, frames, bu, bv, cu, cv):
    """The chart square of face ``f`` clipped by the half-planes of cone planes ``planes`` (L, 3) into
    ``bu, bv``; the vertex count (0 when the cone misses the face)."""
    bu[0], bv[0], bu[1], bv[1], bu[2], bv[2], bu[3], bv[3] = -1.0, -1.0, 1.0, -1.0, 1.0, 1.0, -1.0, 1.0
    return _clip_planes(planes, 0, planes.shape[0], f, frames, bu, bv, 4, cu, cv)


@njit(**_INNER)
def _clip_planes(planes, r0, r1, f, frames, bu, bv, n, cu, cv):
    """The chart polygon ``(bu, bv)[:n]`` of face ``f`` clipped in place by the half-planes of cone planes
    ``planes[r0:r1]``, in order (``_clip_square`` from the whole square); the new vertex count, 0 when empty."""
    for r in range(r0, r1):
        px, py, pz = planes[r, 0], planes[r, 1], planes[r, 2]
        a = px * frames[f, 0, 0] + py * frames[f, 0, 1] + pz * frames[f, 0, 2]
        b = px * frames[f, 1, 0] + py * frames[f, 1, 1] + pz * frames[f, 1, 2]
        c = px * frames[f, 2, 0] + py * frames[f, 2, 1] + pz * frames[f, 2, 2]
        h = np.sqrt(a * a + b * b)
        if h == 0.0 and c == 0.0:
            continue  # no plane
        if h <= 1e-15 * abs(c):
            if c < 0.0:
                return 0  # the whole face lies outside
            continue
        if n + 1 > MAXV:
            return 0
        n = _clip(bu, bv, n, a / h, b / h, c / h, 0.0, cu, cv)
        for i in range(n):
            bu[i] = cu[i]
            bv[i] = cv[i]
        if n < 3:
            return 0
    return n


@njit(**_INNER)
def _store(bu, bv, n, out_uv, k):
    """Write polygon ``(bu, bv)[:n]`` counter-clockwise into ``out_uv[k]``, padded with its last vertex."""
    flip = _shoelace(bu, bv, n) < 0.0
    for i in range(MAXV):
        src = min(i, n - 1)
        if flip:
            src = n - 1 - src
        out_uv[k, i, 0] = bu[src]
        out_uv[k, i, 1] = bv[src]


@njit(**_JIT)
def cones_to_polygons(planes, faces, frames, out_uv, out_n, out_area):
    """Chart polygons of the convex cones ``{d : planes[k] . d >= 0}`` (K, L, 3) on faces ``faces`` (K,): the
    chart square clipped by each plane's half-plane ``(n.e_a) u + (n.e_b) v + n.e_f >= 0``, and their solid
    angles (sr). Zero rows are ignored; a cone that misses the face gives a count of 0."""
    bu = np.empty(MAXV)
    bv = np.empty(MAXV)
    cu = np.empty(MAXV)
    cv = np.empty(MAXV)
    for k in range(planes.shape[0]):
        f = faces[k]
        n = _clip_square(planes[k], f, frames, bu, bv, cu, cv)
        if n < 3:
            out_n[k] = 0
            out_area[k] = 0.0
            continue
        out_area[k] = _lifted_area(bu, bv, n, frames[f])
        _store(bu, bv, n, out_uv, k)
        out_n[k] = n


@njit(**_JIT)
def chart_polygons(boxes, origins, sil_table, sil_len, signs, frames, surface_tol, ahead_tol, face_cap):
    """Every box's cone as chart polygons: ``(box, face, uv, nv, area)`` (``_chart_polygons``)."""
    return _chart_polygons(boxes, origins, sil_table, sil_len, signs, frames, surface_tol, ahead_tol, face_cap)


@njit(**_INNER)
def _chart_polygons(boxes, origins, sil_table, sil_len, signs, frames, surface_tol, ahead_tol, face_cap):
    """Every box's cone as chart polygons, in one pass over the boxes (the logic of
    ``simvis.spherical.chart_plan`` and ``box_chart_polygons``): returns ``(box, face, uv, nv, area)`` with
    up to 6 entries per box, only polygons of positive solid angle.

    Per box: its corners relative to its origin, its front faces (with the tolerance of
    ``simvis.boxes.front_faces``), its silhouette loop from the table; per cube face: if every corner is
    clearly in front of the face's plane, the projected loop (the box on that face alone) or the square clipped
    by the loop's planes; if the face's plane cuts the box and its bounding cap reaches the face, the square
    clipped by the loop's planes.
    """
    nb = boxes.shape[0]
    out_box = np.empty(6 * nb, dtype=np.int64)
    out_face = np.empty(6 * nb, dtype=np.int64)
    out_uv = np.empty((6 * nb, MAXV, 2))
    out_n = np.empty(6 * nb, dtype=np.int64)
    out_area = np.empty(6 * nb)
    cor = np.empty((8, 3))
    cor_tol = np.empty(8)
    loop = np.empty((6, 3))
    planes = np.zeros((6, 3))
    bu, bv, cu, cv = np.empty(MAXV), np.empty(MAXV), np.empty(MAXV), np.empty(MAXV)
    k = 0
    for n in range(nb):
        cx, cy, cz = boxes[n, 0] - origins[n, 0], boxes[n, 1] - origins[n, 1], boxes[n, 2] - origins[n, 2]
        hx, hy, hz = 0.5 * boxes[n, 3], 0.5 * boxes[n, 4], 0.5 * boxes[n, 5]
        c, s = np.cos(boxes[n, 6]), np.sin(boxes[n, 6])
        for q in range(8):
            lx, ly, lz = signs[q, 0] * hx, signs[q, 1] * hy, signs[q, 2] * hz
            cor[q, 0] = c * lx - s * ly + cx
            cor[q, 1] = s * lx + c * ly + cy
            cor[q, 2] = lz + cz
        # front faces: the origin in the box's frame beyond a face's plane (within a relative tolerance)
        ox, oy = -(c * cx + s * cy), -(-s * cx + c * cy)
        oz = -cz
        scale = surface_tol * max(abs(boxes[n, 0]), max(abs(boxes[n, 1]), abs(boxes[n, 2])))
        tx, ty, tz = hx * (1.0 + surface_tol) + scale, hy * (1.0 + surface_tol) + scale, hz * (1.0 + surface_tol) + scale
        mask = 0
        if ox < -tx:
            mask |= 1
        if ox > tx:
            mask |= 2
        if oy < -ty:
            mask |= 4
        if oy > ty:
            mask |= 8
        if oz < -tz:
            mask |= 16
        if oz > tz:
            mask |= 32
        n_loop = sil_len[mask]
        if n_loop == 0:
            continue  # contains the origin (refused before)
        for q in range(6):
            loop[q, 0], loop[q, 1], loop[q, 2] = cor[sil_table[mask, q], 0], cor[sil_table[mask, q], 1], \
                cor[sil_table[mask, q], 2]
        # the loop's planes through the origin, into the cone (towards the box centre)
        have_planes = False
        # which face each corner's direction lies on; single: all on one
        f0 = -1
        single = True
        for q in range(8):
            ax = 0
            best = abs(cor[q, 0])
            if abs(cor[q, 1]) > best:
                ax, best = 1, abs(cor[q, 1])
            if abs(cor[q, 2]) > best:
                ax = 2
            fq = 2 * ax + (1 if cor[q, ax] < 0.0 else 0)
            if q == 0:
                f0 = fq
            elif fq != f0:
                single = False
        dist = np.sqrt(cx * cx + cy * cy + cz * cz)
        radius = np.sqrt(hx * hx + hy * hy + hz * hz)
        half = np.arcsin(min(radius / dist, 1.0)) if dist > radius else np.pi
        reach = half + face_cap + 1e-9  # a cube face is cut only within this angle of the box's centre
        cos_reach = np.cos(reach) if reach < np.pi else -2.0  # (beyond pi: every angle is within reach)
        for q in range(8):  # each corner's ahead threshold once, not once per cube face (the same values)
            cor_tol[q] = ahead_tol * np.sqrt(cor[q, 0] ** 2 + cor[q, 1] ** 2 + cor[q, 2] ** 2)
        for f in range(6):
            ex, ey, ez = frames[f, 2, 0], frames[f, 2, 1], frames[f, 2, 2]
            ahead = True
            anyfront = False
            for q in range(8):
                al = cor[q, 0] * ex + cor[q, 1] * ey + cor[q, 2] * ez
                if not (al > cor_tol[q]):
                    ahead = False
                if al > 0.0:
                    anyfront = True
                if anyfront and not ahead:
                    break  # both answers are final
            project = ahead and (not single or f == f0)
            cut = anyfront and not ahead
            if cut:
                cosang = min(max((cx * ex + cy * ey + cz * ez) / dist, -1.0), 1.0)
                # arccos only near the threshold: clearly beyond it (in cosine, with a margin far above
                # rounding) the answer is the same
                if cosang < cos_reach - 1e-12:
                    cut = False
                elif cosang <= cos_reach + 1e-12 and np.arccos(cosang) > reach:
                    cut = False
            if not (project or cut):
                continue
            m = 0
            area = 0.0
            if project and single:
                for q in range(n_loop):
                    dx = loop[q, 0] * frames[f, 0, 0] + loop[q, 1] * frames[f, 0, 1] + loop[q, 2] * frames[f, 0, 2]
                    dy = loop[q, 0] * frames[f, 1, 0] + loop[q, 1] * frames[f, 1, 1] + loop[q, 2] * frames[f, 1, 2]
                    dz = loop[q, 0] * ex + loop[q, 1] * ey + loop[q, 2] * ez
                    bu[q], bv[q] = dx / dz, dy / dz
                m = n_loop
                la, lb = _norm(loop[0, 0], loop[0, 1], loop[0, 2]), _norm(loop[1, 0], loop[1, 1], loop[1, 2])
                for q in range(1, n_loop - 1):
                    lc = _norm(loop[q + 1, 0], loop[q + 1, 1], loop[q + 1, 2])
                    area += _tri_n(loop[0, 0], loop[0, 1], loop[0, 2], loop[q, 0], loop[q, 1], loop[q, 2],
                                   loop[q + 1, 0], loop[q + 1, 1], loop[q + 1, 2], la, lb, lc)
                    lb = lc
                area = abs(area)
            else:
                if not have_planes:
                    inner2 = cx * cx + cy * cy + cz * cz
                    for q in range(6):
                        a0, a1, a2 = loop[q, 0], loop[q, 1], loop[q, 2]
                        b0, b1, b2 = loop[(q + 1) % 6, 0], loop[(q + 1) % 6, 1], loop[(q + 1) % 6, 2]
                        p0, p1, p2 = a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0
                        d = p0 * cx + p1 * cy + p2 * cz
                        sg = 1.0 if d > 0.0 else (-1.0 if d < 0.0 else 0.0)
                        p0, p1, p2 = sg * p0, sg * p1, sg * p2
                        nrm = np.sqrt(p0 * p0 + p1 * p1 + p2 * p2)
                        if nrm > 1e-12 * inner2:
                            planes[q, 0], planes[q, 1], planes[q, 2] = p0 / nrm, p1 / nrm, p2 / nrm
                        else:
                            planes[q, 0], planes[q, 1], planes[q, 2] = 0.0, 0.0, 0.0
                    have_planes = True
                m = _clip_square(planes, f, frames, bu, bv, cu, cv)
                if m >= 3:
                    area = _lifted_area(bu, bv, m, frames[f])
            if m < 3 or not (area > 0.0):
                continue
            _store(bu, bv, m, out_uv, k)
            out_box[k], out_face[k], out_n[k], out_area[k] = n, f, m, area
            k += 1
    return out_box[:k], out_face[:k], out_uv[:k], out_n[:k], out_area[:k]


@njit(**_INNER)
def _edge_lines(uv, nv, o, la, lb, lc):
    """The edge lines of convex polygon ``o``, inside on the left (counter-clockwise), as unit normals
    ``la u + lb v + lc >= 0`` into ``la, lb, lc``; their count (below 3: no area to cover)."""
    m = nv[o]
    if m < 3:
        return 0
    n_l = 0
    ou0 = ou1 = uv[o, 0, 0]
    ov0 = ov1 = uv[o, 0, 1]
    for i in range(m):
        ou0, ou1 = min(ou0, uv[o, i, 0]), max(ou1, uv[o, i, 0])
        ov0, ov1 = min(ov0, uv[o, i, 1]), max(ov1, uv[o, i, 1])
    # an edge much shorter than the polygon has a direction fixed by rounding: its line is left out (the lines of
    # its neighbours meet within rounding of it, so the polygon is unchanged but for a sliver)
    short = 1e-7 * max(ou1 - ou0, ov1 - ov0)
    for i in range(m):
        j = i + 1 if i + 1 < m else 0
        eu, ev = uv[o, j, 0] - uv[o, i, 0], uv[o, j, 1] - uv[o, i, 1]
        h = np.sqrt(eu * eu + ev * ev)
        if h <= short or h <= 1e-300:
            continue
        la[n_l], lb[n_l] = -ev / h, eu / h
        lc[n_l] = -(la[n_l] * uv[o, i, 0] + lb[n_l] * uv[o, i, 1])
        n_l += 1
    return n_l


@njit(**_INNER)
def _inside_lines(uv, n, t, la, lb, lc, n_l, eps):
    """Whether the first ``n`` vertices of polygon ``t`` lie inside every line ``la u + lb v + lc >= -eps`` (of an
    occluder with ``n_l >= 3`` lines): ``_subtract_one``'s test that the occluder covers a piece."""
    if n_l < 3:
        return False
    for k in range(n_l):
        for i in range(n):
            if la[k] * uv[t, i, 0] + lb[k] * uv[t, i, 1] + lc[k] < -eps:
                return False
    return True


@njit(**_INNER)
def _subtract_one(uv, nv, frames, faces, t, occ, pool_u, pool_v, ps, pc, qs, qc, pb, qb, la, lb, lc, n_line, cu, cv,
                  du, dv):
    """Visible solid angle of target polygon ``t`` minus the polygons ``occ``; -1.0 where the buffers are too
    small (the caller retries with larger ones). ``la, lb, lc`` (K, MAXV) and ``n_line`` (K,): each occluder
    polygon's edge lines (``_edge_lines``), computed once by the caller for every target they cover. The pieces
    are runs of the pool (``ps`` starts, ``pc`` counts, ``pb`` (P, 4) chart bounds u0, u1, v0, v1, kept from when
    each piece is made; ``qs, qc, qb``: the next generation's)."""
    cap_pool, cap_pieces, cap_v = pool_u.shape[0], ps.shape[0], cu.shape[0]
    n0 = nv[t]
    if n0 < 3:
        return 0.0
    umin = umax = uv[t, 0, 0]
    vmin = vmax = uv[t, 0, 1]
    for i in range(n0):
        pool_u[i] = uv[t, i, 0]
        pool_v[i] = uv[t, i, 1]
        umin, umax = min(umin, pool_u[i]), max(umax, pool_u[i])
        vmin, vmax = min(vmin, pool_v[i]), max(vmax, pool_v[i])
    eps = max(1e-11 * max(umax - umin, vmax - vmin), 1e-15)
    min_area = 1e-14 * abs(_shoelace(pool_u, pool_v, n0))
    pool_n = n0
    ps[0], pc[0] = 0, n0
    pb[0, 0], pb[0, 1], pb[0, 2], pb[0, 3] = umin, umax, vmin, vmax
    n_p = 1
    for e in range(occ.shape[0]):
        o = occ[e]
        if nv[o] < 3:
            continue
        n_l = n_line[o]
        if n_l < 3:
            continue
        ou0 = ou1 = uv[o, 0, 0]
        ov0 = ov1 = uv[o, 0, 1]
        for i in range(nv[o]):
            ou0, ou1 = min(ou0, uv[o, i, 0]), max(ou1, uv[o, i, 0])
            ov0, ov1 = min(ov0, uv[o, i, 1]), max(ov1, uv[o, i, 1])
        n_q = 0
        for p in range(n_p):
            s0, c0 = ps[p], pc[p]
            pu0, pu1, pv0, pv1 = pb[p, 0], pb[p, 1], pb[p, 2], pb[p, 3]
            if n_q + n_l + 1 > cap_pieces or pool_n + (c0 + n_l) * (n_l + 1) > cap_pool or c0 + n_l + 2 > cap_v:
                return -1.0
            if pu0 >= ou1 - eps or ou0 >= pu1 - eps or pv0 >= ov1 - eps or ov0 >= pv1 - eps:
                qs[n_q], qc[n_q] = s0, c0  # disjoint bounds: the piece stays as it is
                qb[n_q, 0], qb[n_q, 1], qb[n_q, 2], qb[n_q, 3] = pu0, pu1, pv0, pv1
                n_q += 1
                continue
            for i in range(c0):
                cu[i] = pool_u[s0 + i]
                cv[i] = pool_v[s0 + i]
            n_c = c0
            untouched = True
            covered = True
            for k in range(n_l):
                a, b, c = la[o, k], lb[o, k], lc[o, k]
                inside = True
                outside = True
                for i in range(n_c):
                    sv = a * cu[i] + b * cv[i] + c
                    if sv < -eps:
                        inside = False
                    if sv > eps:
                        outside = False
                if inside:
                    continue
                if outside:
                    covered = False  # the rest of the piece misses the occluder: kept below
                    break
                # the part outside this edge is visible (a new piece), the rest goes on to the next edge
                n_d = _clip(cu, cv, n_c, -a, -b, -c, eps, du, dv)
                if n_d >= 3 and abs(_shoelace(du, dv, n_d)) > min_area:
                    _keep_piece(du, dv, n_d, pool_u, pool_v, pool_n, qb, n_q)
                    qs[n_q], qc[n_q] = pool_n, n_d
                    n_q += 1
                    pool_n += n_d
                untouched = False
                n_c = _clip(cu, cv, n_c, a, b, c, eps, du, dv)
                for i in range(n_c):
                    cu[i] = du[i]
                    cv[i] = dv[i]
                if n_c < 3 or abs(_shoelace(cu, cv, n_c)) <= min_area:
                    break
            if covered or n_c < 3:
                continue
            if untouched:
                qs[n_q], qc[n_q] = s0, c0
                qb[n_q, 0], qb[n_q, 1], qb[n_q, 2], qb[n_q, 3] = pu0, pu1, pv0, pv1
            else:
                _keep_piece(cu, cv, n_c, pool_u, pool_v, pool_n, qb, n_q)
                qs[n_q], qc[n_q] = pool_n, n_c
                pool_n += n_c
            n_q += 1
        for p in range(n_q):
            ps[p], pc[p] = qs[p], qc[p]
            pb[p, 0], pb[p, 1], pb[p, 2], pb[p, 3] = qb[p, 0], qb[p, 1], qb[p, 2], qb[p, 3]
        n_p = n_q
        if n_p == 0:
            return 0.0
    fr = frames[faces[t]]
    total = 0.0
    for p in range(n_p):
        s0, c0 = ps[p], pc[p]
        total += _lifted_area(pool_u[s0 : s0 + c0], pool_v[s0 : s0 + c0], c0, fr)
    return total


@njit(**_INNER)
def _keep_piece(u, v, n, pool_u, pool_v, at, bounds, k):
    """Polygon ``(u, v)[:n]`` into the pool at ``at``, its chart bounds into ``bounds[k]``."""
    u0 = u1 = u[0]
    v0 = v1 = v[0]
    for i in range(n):
        pool_u[at + i] = u[i]
        pool_v[at + i] = v[i]
        u0, u1 = min(u0, u[i]), max(u1, u[i])
        v0, v1 = min(v0, v[i]), max(v1, v[i])
    bounds[k, 0], bounds[k, 1], bounds[k, 2], bounds[k, 3] = u0, u1, v0, v1


@njit(**_JIT)
def _subtract_all(uv, nv, faces, frames, targets, occ_start, occ_idx, cap):
    out = np.zeros(targets.shape[0])
    pool_u, pool_v = np.empty(16 * cap), np.empty(16 * cap)
    ps, pc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    qs, qc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    pb, qb = np.empty((cap, 4)), np.empty((cap, 4))
    # the edge lines of every polygon used as an occluder, once
    la, lb, lc = np.empty((uv.shape[0], MAXV)), np.empty((uv.shape[0], MAXV)), np.empty((uv.shape[0], MAXV))
    n_line = np.full(uv.shape[0], -1, dtype=np.int64)
    for e in range(occ_idx.shape[0]):
        o = occ_idx[e]
        if n_line[o] < 0:
            n_line[o] = _edge_lines(uv, nv, o, la[o], lb[o], lc[o])
    cu, cv, du, dv = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
    for r in range(targets.shape[0]):
        out[r] = _subtract_one(uv, nv, frames, faces, targets[r], occ_idx[occ_start[r] : occ_start[r + 1]],
                               pool_u, pool_v, ps, pc, qs, qc, pb, qb, la, lb, lc, n_line, cu, cv, du, dv)
    return out


def subtract_occluders(
    uv: NDArray[np.float64], nv: NDArray[np.int64], faces: NDArray[np.intp], frames: NDArray[np.float64],
    targets: NDArray[np.int64], occ_start: NDArray[np.int64], occ_idx: NDArray[np.int64],
) -> NDArray[np.float64]:
    """Visible solid angle (sr) of each target polygon: ``targets[r]`` minus the union of the polygons
    ``occ_idx[occ_start[r]:occ_start[r + 1]]`` (all stored in ``uv``/``nv``, on the target's face).

    The target is kept as disjoint convex pieces; each occluder splits every piece it overlaps along its edge
    lines and removes the part inside all of them. Vertices within ``1e-11`` of the target's size of a line
    count as on it; pieces below ``1e-14`` of the target's chart area are dropped (rounding slivers). Buffers
    start small and grow for the targets that need more.
    """
    out = _subtract_all(uv, nv, faces, frames, targets, occ_start, occ_idx, 256)
    cap = 256
    while (out < 0).any():
        cap *= 8
        redo = np.flatnonzero(out < 0)
        starts = np.concatenate([[0], np.cumsum(occ_start[redo + 1] - occ_start[redo])]).astype(np.int64)
        idx = np.concatenate([occ_idx[occ_start[r] : occ_start[r + 1]] for r in redo]).astype(np.int64)
        out[redo] = _subtract_all(uv, nv, faces, frames, targets[redo], starts, idx, cap)
    return out


def _dot(a, b):
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def polygon_areas(uv: NDArray[np.float64], faces: NDArray[np.intp], frames: NDArray[np.float64]) -> NDArray[np.float64]:
    """Solid angle (sr) of each stored polygon (K,): a Van Oosterom--Strackee fan over the lifted vertices
    (the padding repeats a vertex and adds zero)."""
    if len(uv) == 0:
        return np.zeros(0)
    fr = frames[faces]  # (K, 3, 3)
    d = uv[..., 0:1] * fr[:, None, 0] + uv[..., 1:2] * fr[:, None, 1] + fr[:, None, 2]  # (K, MAXV, 3)
    a, b, c = d[:, :1], d[:, 1:-1], d[:, 2:]
    la, lb, lc = (np.sqrt(_dot(x, x)) for x in (a, b, c))
    cross = np.stack([b[..., 1] * c[..., 2] - b[..., 2] * c[..., 1], b[..., 2] * c[..., 0] - b[..., 0] * c[..., 2],
                      b[..., 0] * c[..., 1] - b[..., 1] * c[..., 0]], -1)
    num = _dot(a, cross)
    den = la * lb * lc + _dot(a, b) * lc + _dot(a, c) * lb + _dot(b, c) * la
    return np.abs(2.0 * np.arctan2(num, den).sum(axis=1))


def padded_polygons(uv: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """Convex chart loops ``uv`` (E, L, 2) with ``n`` (E,) real vertices as stored polygons (E, MAXV, 2):
    counter-clockwise, padded with their last vertex."""
    k = np.arange(MAXV)
    src = np.minimum(k[None], n[:, None] - 1)  # (E, MAXV)
    flip = _loop_area2(uv, n) < 0
    src = np.where(flip[:, None], n[:, None] - 1 - src, src)
    return uv[np.arange(len(uv))[:, None], src]


def _loop_area2(uv: NDArray[np.float64], n: NDArray[np.int64]) -> NDArray[np.float64]:
    """Twice the signed planar area of each loop's first ``n`` vertices."""
    L = uv.shape[1]
    ar = np.arange(L)[None]
    nxt = uv[np.arange(len(uv))[:, None], np.where(ar + 1 < n[:, None], ar + 1, 0)]
    real = ar < n[:, None]
    return np.where(real, uv[..., 0] * nxt[..., 1] - nxt[..., 0] * uv[..., 1], 0.0).sum(axis=1)


@njit(**_INNER)
def _separated_order(bi, bj, ri, rj, ci, si, cj, sj):
    """``simvis.occlusion``'s depth order of one box pair: +1 ``j`` first, -1 ``i`` first, 0 they intersect.

    The separating axis test on z and the 4 horizontal face normals, term by term the arithmetic of the
    vectorized form it replaces (same products in the same order, so the same decisions at touching pairs).
    """
    cd = abs(ci * cj + si * sj)
    sd = abs(si * cj - ci * sj)
    hxi, hyi, hzi = 0.5 * bi[3], 0.5 * bi[4], 0.5 * bi[5]
    hxj, hyj, hzj = 0.5 * bj[3], 0.5 * bj[4], 0.5 * bj[5]
    pi0, pj0 = ri[2], rj[2]
    pi1, pj1 = ri[0] * ci + ri[1] * si, rj[0] * ci + rj[1] * si
    pi2, pj2 = -ri[0] * si + ri[1] * ci, -rj[0] * si + rj[1] * ci
    pi3, pj3 = ri[0] * cj + ri[1] * sj, rj[0] * cj + rj[1] * sj
    pi4, pj4 = -ri[0] * sj + ri[1] * cj, -rj[0] * sj + rj[1] * cj
    e_i = (hzi, hxi, hyi, cd * hxi + sd * hyi, sd * hxi + cd * hyi)
    e_j = (hzj, cd * hxj + sd * hyj, sd * hxj + cd * hyj, hxj, hyj)
    p_i = (pi0, pi1, pi2, pi3, pi4)
    p_j = (pj0, pj1, pj2, pj3, pj4)
    for k in range(5):
        diff = p_j[k] - p_i[k]
        if abs(diff) - (e_i[k] + e_j[k]) >= -1e-12 * (1.0 + abs(p_i[k]) + abs(p_j[k])):
            sign = 1.0 if diff > 0 else (-1.0 if diff < 0 else 0.0)
            return 1 if sign * p_j[k] - e_j[k] <= 0 else -1
    return 0


@njit(**_INNER)
def _same_axis(px, py, qx, qy, tol):
    """``p = +-q`` within ``tol`` (max norm)."""
    return max(abs(px - qx), abs(py - qy)) <= tol or max(abs(px + qx), abs(py + qy)) <= tol


@njit(**_INNER)
def _coincident_pair(bi, bj, ci, si, cj, sj):
    """Whether two boxes are the same box within ``1e-9`` of their distance scale, in any spelling of heading and
    sizes (the same centre and height and the same half-axis vectors ``{+-a, +-b}``: the same 8 corners)."""
    m = 1.0
    for k in range(3):
        m = max(m, abs(bi[k]), abs(bj[k]))
    tol = 1e-9 * m
    for k in range(3):
        if abs(bi[k] - bj[k]) > tol:
            return False
    if abs(bi[5] - bj[5]) > 2 * tol:
        return False
    aix, aiy = 0.5 * bi[3] * ci, 0.5 * bi[3] * si
    bix, biy = -0.5 * bi[4] * si, 0.5 * bi[4] * ci
    ajx, ajy = 0.5 * bj[3] * cj, 0.5 * bj[3] * sj
    bjx, bjy = -0.5 * bj[4] * sj, 0.5 * bj[4] * cj
    return ((_same_axis(aix, aiy, ajx, ajy, tol) and _same_axis(bix, biy, bjx, bjy, tol))
            or (_same_axis(aix, aiy, bjx, bjy, tol) and _same_axis(bix, biy, ajx, ajy, tol)))


@njit(**_JIT)
def depth_order(boxes, rel, cos_h, sin_h, ia, ib, neither):
    """Depth order of box pairs ``(ia[k], ib[k])``: +1 ``ib`` is first along every ray they share, -1 ``ia`` is,
    0 they interpenetrate, ``neither`` for coincident boxes (a tie hides neither).

    ``rel`` are the centres relative to the origin (one origin per row allowed), ``cos_h``, ``sin_h`` the
    headings' cosines and sines (computed once by numpy, so every route sees the same values).
    """
    out = np.empty(ia.shape[0], dtype=np.int8)
    for k in range(ia.shape[0]):
        i, j = ia[k], ib[k]
        o = _separated_order(boxes[i], boxes[j], rel[i], rel[j], cos_h[i], sin_h[i], cos_h[j], sin_h[j])
        if o == 0 and _coincident_pair(boxes[i], boxes[j], cos_h[i], sin_h[i], cos_h[j], sin_h[j]):
            o = neither
        out[k] = o
    return out


@njit(**_JIT)
def interpenetration_planes(corners, normals, front, faces_tbl, neighbour, li, lj):
    """The cones of the directions where box ``lj[p]`` is entered before box ``li[p]``, one per pair of front faces
    ``(fi, fj)`` (``fi`` major, as ``np.nonzero`` orders them): 9 planes through the origin each, ``(K, 9, 3)``,
    and the pair each belongs to ``(K,)``.

    ``corners`` (B, 8, 3) relative to the origin, ``normals`` (B, 6, 3) outward, ``front`` (B, 6) of the boxes
    involved; ``faces_tbl`` the corner indices of each face (``simvis.boxes.FACES``), ``neighbour`` the face on
    the other side of each face edge. Rows 0-3: the target face's edge planes, zeroed on the sides beyond the
    target's own silhouette (nothing to hide there, and no piece runs along its outline); rows 4-7: the other
    face's edge planes; row 8: ``h_i n_j - h_j n_i``, where ``j``'s entry depth is the smaller. Pairs of faces
    in one plane (a tie on every shared ray) hide nothing and give no cone.
    """
    n_pairs = li.shape[0]
    planes = np.empty((n_pairs * 36, 9, 3))
    owner = np.empty(n_pairs * 36, dtype=np.int64)
    en_i = np.empty((4, 3))
    en_j = np.empty((4, 3))
    pairs = np.empty((36, 2), dtype=np.int64)
    k = 0
    for p in range(n_pairs):
        k1 = _pair_planes(corners, normals, front, faces_tbl, neighbour, li[p], lj[p], planes, k, en_i, en_j, pairs)
        owner[k:k1] = p
        k = k1
    return planes[:k], owner[:k]


@njit(**_INNER)
def _face_edge_planes(corners, box, f, faces_tbl, en):
    """The planes through the origin and each edge of face ``f`` of box ``box``, oriented into the face's cone
    (towards the face centre), into ``en`` (4, 3)."""
    c0 = c1 = c2 = 0.0
    for q in range(4):
        v = corners[box, faces_tbl[f, q]]
        c0 += v[0]
        c1 += v[1]
        c2 += v[2]
    c0, c1, c2 = c0 / 4.0, c1 / 4.0, c2 / 4.0
    for q in range(4):
        u = corners[box, faces_tbl[f, q]]
        v = corners[box, faces_tbl[f, (q + 1) % 4]]
        x = u[1] * v[2] - u[2] * v[1]
        y = u[2] * v[0] - u[0] * v[2]
        z = u[0] * v[1] - u[1] * v[0]
        d = x * c0 + y * c1 + z * c2
        sg = 1.0 if d > 0 else (-1.0 if d < 0 else 0.0)
        en[q, 0], en[q, 1], en[q, 2] = x * sg, y * sg, z * sg


@njit(**_INNER)
def _target_face_rows(corners, front, faces_tbl, neighbour, a, fa, en, rows):
    """Rows 0-3 of the cones of target face ``fa`` of box ``a`` into ``rows[0:4]``: its edge planes, zeroed on the
    sides beyond the target's own silhouette."""
    _face_edge_planes(corners, a, fa, faces_tbl, en)
    for q in range(4):
        keep = 1.0 if front[a, neighbour[fa, q]] else 0.0
        for c in range(3):
            rows[q, c] = en[q, c] * keep


@njit(**_INNER)
def _other_face_rows(corners, normals, faces_tbl, a, fa, b, fb, en, rows):
    """Rows 4-8 of the cone of (target face ``fa`` of box ``a``, face ``fb`` of box ``b``) into ``rows[4:9]``: ``fb``'s
    edge planes and the entry-depth split ``h_a n_b - h_b n_a``; False where the two faces lie in one plane (equal
    depth on every shared ray: no cone)."""
    _face_edge_planes(corners, b, fb, faces_tbl, en)
    return _split_rows(corners, normals, faces_tbl, a, fa, b, fb, en, rows)


@njit(**_INNER)
def _split_rows(corners, normals, faces_tbl, a, fa, b, fb, en, rows):
    """``_other_face_rows`` given ``fb``'s edge planes ``en`` (4, 3) (``_face_edge_planes``, made once per face)."""
    ni, nj = normals[a, fa], normals[b, fb]
    qi, qj = corners[a, faces_tbl[fa, 0]], corners[b, faces_tbl[fb, 0]]
    h_i = ni[0] * qi[0] + ni[1] * qi[1] + ni[2] * qi[2]
    h_j = nj[0] * qj[0] + nj[1] * qj[1] + nj[2] * qj[2]
    w0 = h_i * nj[0] - h_j * ni[0]
    w1 = h_i * nj[1] - h_j * ni[1]
    w2 = h_i * nj[2] - h_j * ni[2]
    if not np.sqrt(w0 * w0 + w1 * w1 + w2 * w2) > 1e-9 * (abs(h_i) + abs(h_j)):
        return False
    for q in range(4):
        for c in range(3):
            rows[4 + q, c] = en[q, c]
    rows[8, 0], rows[8, 1], rows[8, 2] = w0, w1, w2
    return True


@njit(**_INNER)
def _pair_planes(corners, normals, front, faces_tbl, neighbour, a, b, planes, k, en_i, en_j, pairs):
    """``interpenetration_planes`` of one pair (target box ``a``, other box ``b``): its cones written into
    ``planes[k:]`` (``pairs`` (36, 2): room for the front-face pairs); returns the next free row."""
    for r in range(_front_face_pairs(front, a, b, pairs)):
        fa, fb = pairs[r, 0], pairs[r, 1]
        _target_face_rows(corners, front, faces_tbl, neighbour, a, fa, en_i, planes[k])
        if _other_face_rows(corners, normals, faces_tbl, a, fa, b, fb, en_j, planes[k]):
            k += 1
    return k


@njit(**_INNER)
def _front_face_pairs(front, a, b, out):
    """The pairs ``(fa, fb)`` of a front face of box ``a`` and one of box ``b``, ``fa`` major, into ``out`` (36, 2);
    their count."""
    n = 0
    for fa in range(6):
        if front[a, fa]:
            for fb in range(6):
                if front[b, fb]:
                    out[n, 0], out[n, 1] = fa, fb
                    n += 1
    return n


@njit(**_JIT)
def sweep_pairs(order, end, bounds, is_target, targets_occlude, p0, p1):
    """Pairs of the broad phase's sweep for sorted positions ``p0 .. p1 - 1``: each position with the later ones
    that start before it ends on u (``end``), kept where the chart bounds overlap strictly on u and v and at least
    one is a target (exactly one with ``targets_occlude=False``). Polygon indices ``(a, b)``, in sweep order."""
    n = 0
    for pos in range(p0, p1):
        if end[pos] > pos + 1:
            n += end[pos] - pos - 1
    a_out = np.empty(n, dtype=np.int64)
    b_out = np.empty(n, dtype=np.int64)
    k = 0
    for pos in range(p0, p1):
        a = order[pos]
        for q in range(pos + 1, end[pos]):
            b = order[q]
            if not (bounds[a, 1] < bounds[b, 3] and bounds[b, 1] < bounds[a, 3] and bounds[a, 0] < bounds[b, 2]):
                continue
            ta, tb = is_target[a], is_target[b]
            if (ta or tb) if targets_occlude else (ta != tb):
                a_out[k] = a
                b_out[k] = b
                k += 1
    return a_out[:k], b_out[:k]


@njit(**_INNER)
def _box_frames(boxes, origin, cos_h, sin_h, surface_tol, signs, corners, normals, front):
    """Each box's corners relative to ``origin`` (N, 8, 3), outward face normals (N, 6, 3) and front faces (N, 6):
    the arithmetic of ``simvis.boxes.box_corners``, ``face_normals`` and ``front_faces`` term by term (the same
    products and sums in the same order), so both routes see the same values."""
    for n in range(boxes.shape[0]):
        c, s = cos_h[n], sin_h[n]
        for q in range(8):
            lx, ly, lz = signs[q, 0] * (0.5 * boxes[n, 3]), signs[q, 1] * (0.5 * boxes[n, 4]), \
                signs[q, 2] * (0.5 * boxes[n, 5])
            corners[n, q, 0] = (c * lx - s * ly + boxes[n, 0]) - origin[0]
            corners[n, q, 1] = (s * lx + c * ly + boxes[n, 1]) - origin[1]
            corners[n, q, 2] = (lz + boxes[n, 2]) - origin[2]
        # FACES order: -x, +x, -y, +y, -z, +z of the box frame, rotated about z
        normals[n, 0, 0], normals[n, 0, 1], normals[n, 0, 2] = -c, -s, 0.0
        normals[n, 1, 0], normals[n, 1, 1], normals[n, 1, 2] = c, s, 0.0
        normals[n, 2, 0], normals[n, 2, 1], normals[n, 2, 2] = s, -c, 0.0
        normals[n, 3, 0], normals[n, 3, 1], normals[n, 3, 2] = -s, c, 0.0
        normals[n, 4, 0], normals[n, 4, 1], normals[n, 4, 2] = 0.0, 0.0, -1.0
        normals[n, 5, 0], normals[n, 5, 1], normals[n, 5, 2] = 0.0, 0.0, 1.0
        _front_faces(boxes, origin, n, c, s, surface_tol, front[n])


@njit(**_INNER)
def _front_faces(boxes, origin, n, c, s, surface_tol, out):
    """``simvis.boxes.front_faces`` of box ``n`` (heading cosine ``c``, sine ``s``) into ``out`` (6,), with its
    arithmetic: the origin in the box frame beyond a face's plane by more than the surface tolerance."""
    r0, r1, r2 = origin[0] - boxes[n, 0], origin[1] - boxes[n, 1], origin[2] - boxes[n, 2]
    ox, oy, oz = c * r0 + s * r1, -s * r0 + c * r1, r2
    big = max(abs(boxes[n, 0]), max(abs(boxes[n, 1]), abs(boxes[n, 2])))
    hx = 0.5 * boxes[n, 3] * (1.0 + surface_tol) + surface_tol * big
    hy = 0.5 * boxes[n, 4] * (1.0 + surface_tol) + surface_tol * big
    hz = 0.5 * boxes[n, 5] * (1.0 + surface_tol) + surface_tol * big
    out[0], out[1] = ox < -hx, ox > hx
    out[2], out[3] = oy < -hy, oy > hy
    out[4], out[5] = oz < -hz, oz > hz


@njit(**_JIT)
def contains_origin(boxes, origin, cos_h, sin_h, surface_tol):
    """``simvis.boxes.contains_origin`` compiled (no face faces the origin), for boxes (N, 7) with their headings'
    cosines and sines (N,) computed by numpy: the same arithmetic, the same answer."""
    out = np.empty(boxes.shape[0], dtype=np.bool_)
    front = np.empty(6, dtype=np.bool_)
    for n in range(boxes.shape[0]):
        _front_faces(boxes, origin, n, cos_h[n], sin_h[n], surface_tol, front)
        out[n] = not (front[0] or front[1] or front[2] or front[3] or front[4] or front[5])
    return out


@njit(**_JIT)
def probe_visibility(boxes, origin, n_probes, cos_h, sin_h, depth, neither, sil_table, sil_len, signs, frames,
                     faces_tbl, neighbour, surface_tol, ahead_tol, face_cap):
    """Visibility of the first ``n_probes`` rows of ``boxes`` (probes) against the other rows (occluders) only, in
    one pass: the route of ``simvis.occlusion``'s exact kernel for one probe at a time, for all probes at once.

    Chart polygons of every box once (``_chart_polygons``); then per probe polygon, the occluder polygons of its
    face are visited in the broad phase's sweep order (sorted by lower u bound), culled by their chart bounds
    (the angular boxes must overlap strictly, with the sweep's arithmetic) and by depth (``depth``: the
    separating-axis order of ``depth_order``, so an occluder behind the probe is dropped; else the centre-distance
    rule); an occluder in front is taken whole, an interpenetrating one as the cones where it is entered first
    (the rows of ``_pair_planes``, clipped as ``_clip_square`` clips them). The occluders are subtracted largest first
    (``_subtract_one``), in the order the one-probe route uses, so each value equals ``visibility([probe],
    occluders=...)`` up to rounding. Returns (n_probes,) visibilities in [0, 1]; 1 for a probe with no area.
    """
    nb = boxes.shape[0]
    origins = np.empty((nb, 3))
    for n in range(nb):
        origins[n, 0], origins[n, 1], origins[n, 2] = origin[0], origin[1], origin[2]
    box, face, uv, nv, area = _chart_polygons(boxes, origins, sil_table, sil_len, signs, frames, surface_tol,
                                              ahead_tol, face_cap)
    n_poly = box.shape[0]
    u0, v0, u1, v1 = np.empty(n_poly), np.empty(n_poly), np.empty(n_poly), np.empty(n_poly)
    for k in range(n_poly):
        u0[k], u1[k], v0[k], v1[k] = uv[k, 0, 0], uv[k, 0, 0], uv[k, 0, 1], uv[k, 0, 1]
        for i in range(1, MAXV):
            u0[k], u1[k] = min(u0[k], uv[k, i, 0]), max(u1[k], uv[k, i, 0])
            v0[k], v1[k] = min(v0[k], uv[k, i, 1]), max(v1[k], uv[k, i, 1])
    # occluder polygons of each face, sorted by lower u bound (stable: ties by index), as the sweep orders them
    first_occ = n_poly
    for k in range(n_poly):
        if box[k] >= n_probes:
            first_occ = k
            break
    n_occ = n_poly - first_occ
    occ_sorted = np.empty(n_occ, dtype=np.int64)
    face_start = np.zeros(7, dtype=np.int64)
    for k in range(first_occ, n_poly):
        face_start[face[k] + 1] += 1
    for f in range(6):
        face_start[f + 1] += face_start[f]
    fill = face_start[:6].copy()
    for k in range(first_occ, n_poly):
        occ_sorted[fill[face[k]]] = k
        fill[face[k]] += 1
    for f in range(6):
        seg = occ_sorted[face_start[f] : face_start[f + 1]]
        occ_sorted[face_start[f] : face_start[f + 1]] = seg[np.argsort(u0[seg], kind="mergesort")]
    rel = np.empty((nb, 3))
    dist = np.empty(nb)
    for n in range(nb):
        rel[n, 0], rel[n, 1], rel[n, 2] = boxes[n, 0] - origin[0], boxes[n, 1] - origin[1], boxes[n, 2] - origin[2]
        dist[n] = np.sqrt(rel[n, 0] * rel[n, 0] + rel[n, 1] * rel[n, 1] + rel[n, 2] * rel[n, 2])
    corners, normals = np.empty((nb, 8, 3)), np.empty((nb, 6, 3))
    front = np.zeros((nb, 6), dtype=np.bool_)
    if depth:
        _box_frames(boxes, origin, cos_h, sin_h, surface_tol, signs, corners, normals, front)

    # every polygon in one set of arrays: the chart polygons (rows < n_poly), then room for the interpenetration
    # cones of the probe polygon at hand (rows n_poly ..), so that _subtract_one reads the occluders where they
    # are instead of from per-probe copies
    spare = 64
    g_uv = np.empty((n_poly + spare, MAXV, 2))
    g_nv = np.empty(n_poly + spare, dtype=np.int64)
    for k in range(n_poly):
        for v in range(MAXV):
            g_uv[k, v, 0], g_uv[k, v, 1] = uv[k, v, 0], uv[k, v, 1]
        g_nv[k] = nv[k]
    # each occluder polygon's edge lines as _subtract_one draws them: a probe polygon inside all of them is
    # covered by that occluder alone, and its visible area is 0 whatever else is in front
    line_a, line_b, line_c = np.empty((n_poly + spare, MAXV)), np.empty((n_poly + spare, MAXV)), \
        np.empty((n_poly + spare, MAXV))
    n_line = np.zeros(n_poly + spare, dtype=np.int64)
    for q in range(first_occ, n_poly):
        n_line[q] = _edge_lines(uv, nv, q, line_a[q], line_b[q], line_c[q])
    # the edge planes of each occluder face, made when an interpenetrating probe first needs them
    face_en = np.empty((nb, 6, 4, 3))
    face_en_made = np.zeros((nb, 6), dtype=np.bool_)

    seen = np.zeros(n_probes)
    total = np.zeros(n_probes)
    cap_occ = 64
    sub_row = np.empty(cap_occ, dtype=np.int64)  # the occluders of the probe polygon at hand: rows of g_uv
    sub_area = np.empty(cap_occ)
    rows = np.zeros((9, 3))
    sq_u, sq_v, sq_n = np.empty((6, MAXV)), np.empty((6, MAXV)), np.empty(6, dtype=np.int64)
    en_i = np.empty((4, 3))
    bu, bv, cu, cv = np.empty(MAXV), np.empty(MAXV), np.empty(MAXV), np.empty(MAXV)
    cand = np.empty(n_occ, dtype=np.int64)
    face_pairs = np.empty((36, 2), dtype=np.int64)
    cand_kind = np.empty(n_occ, dtype=np.int64)
    order_buf = np.empty(cap_occ, dtype=np.int64)
    cap = 256
    pool_u, pool_v = np.empty(16 * cap), np.empty(16 * cap)
    ps, pc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    qs, qc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
    pb, qb = np.empty((cap, 4)), np.empty((cap, 4))
    wu, wv, du, dv = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
    for t in range(first_occ):
        i = box[t]
        f = face[t]
        total[i] += area[t]
        key = 4.0 * f
        eps = max(1e-11 * max(u1[t] - u0[t], v1[t] - v0[t]), 1e-15)  # _subtract_one's tolerance for this target
        # candidates: strictly overlapping chart bounds (with the sweep's arithmetic), in front or
        # interpenetrating; kind 0/1: in front, after/before the probe in sweep order (the probe is the pair's
        # first box when it comes first), 2/3: interpenetrating, after/before -- the one-probe route's order
        n_c = 0
        covered = False
        for s in range(face_start[f], face_start[f + 1]):
            q = occ_sorted[s]
            later = u0[q] >= u0[t]  # q's index is the larger: on equal bounds it comes after the probe
            if later and not (u0[q] + key < u1[t] + key):
                break  # sorted by lower u bound: no later occluder starts before the probe ends either
            a, b = (t, q) if later else (q, t)
            if not (u0[b] + key < u1[a] + key and v0[a] < v1[b] and v0[b] < v1[a] and u0[a] < u1[b]):
                continue
            j = box[q]
            if depth:
                ia, ib = box[a], box[b]
                o = _separated_order(boxes[ia], boxes[ib], rel[ia], rel[ib], cos_h[ia], sin_h[ia], cos_h[ib],
                                     sin_h[ib])
                if o == 0 and _coincident_pair(boxes[ia], boxes[ib], cos_h[ia], sin_h[ia], cos_h[ib], sin_h[ib]):
                    o = neither
                if not later and (o == 1 or o == -1):
                    o = -o
            else:
                o = 1 if dist[j] < dist[i] else (-1 if dist[j] > dist[i] else neither)
            if o == 1 and _inside_lines(uv, nv[t], t, line_a[q], line_b[q], line_c[q], n_line[q], eps):
                covered = True
                break
            if o == 1 or o == 0:
                cand[n_c] = q
                cand_kind[n_c] = 2 * (1 - o) + (0 if later else 1)
                n_c += 1
        if covered:
            continue
        if n_c == 0:
            seen[i] += area[t]
            continue
        m = 0
        n_cones = 0
        for sq in range(6):
            sq_n[sq] = -1  # the square clipped by each probe face's edge planes: not made yet
        for kind in range(4):
            for r in range(n_c):
                if cand_kind[r] != kind:
                    continue
                q = cand[r]
                if m + 36 > cap_occ:
                    cap_occ *= 2
                    sub_row, sub_area = _grown_rows(sub_row, sub_area, cap_occ)
                if kind < 2:
                    sub_row[m] = q
                    sub_area[m] = area[q]
                    m += 1
                    continue
                # interpenetrating: per pair of front faces (fa of the probe, fb of the occluder), the square
                # clipped by fa's edge planes (kept for every occluder of this probe polygon), then by fb's and
                # the entry-depth split -- the cones of _pair_planes, clipped as _clip_square clips them
                j = box[q]
                for r2 in range(_front_face_pairs(front, i, j, face_pairs)):
                    fa, fb = face_pairs[r2, 0], face_pairs[r2, 1]
                    if sq_n[fa] < 0:
                        _target_face_rows(corners, front, faces_tbl, neighbour, i, fa, en_i, rows)
                        sq_u[fa, 0], sq_v[fa, 0], sq_u[fa, 1], sq_v[fa, 1] = -1.0, -1.0, 1.0, -1.0
                        sq_u[fa, 2], sq_v[fa, 2], sq_u[fa, 3], sq_v[fa, 3] = 1.0, 1.0, -1.0, 1.0
                        sq_n[fa] = _clip_planes(rows, 0, 4, f, frames, sq_u[fa], sq_v[fa], 4, cu, cv)
                    if sq_n[fa] < 3:
                        continue  # the probe face's cone misses this chart face
                    if not face_en_made[j, fb]:
                        _face_edge_planes(corners, j, fb, faces_tbl, face_en[j, fb])
                        face_en_made[j, fb] = True
                    if not _split_rows(corners, normals, faces_tbl, i, fa, j, fb, face_en[j, fb], rows):
                        continue
                    for v in range(sq_n[fa]):
                        bu[v], bv[v] = sq_u[fa, v], sq_v[fa, v]
                    n_cone = _clip_planes(rows, 4, 9, f, frames, bu, bv, sq_n[fa], cu, cv)
                    if n_cone < 3:
                        continue
                    row = n_poly + n_cones
                    if row >= g_uv.shape[0]:
                        g_uv, g_nv, line_a, line_b, line_c, n_line = _grown_polygons(g_uv, g_nv, line_a, line_b,
                                                                                     line_c, n_line,
                                                                                     2 * g_uv.shape[0])
                    sub_area[m] = _lifted_area(bu, bv, n_cone, frames[f])
                    _store(bu, bv, n_cone, g_uv, row)
                    g_nv[row] = n_cone
                    n_line[row] = _edge_lines(g_uv, g_nv, row, line_a[row], line_b[row], line_c[row])
                    sub_row[m] = row
                    n_cones += 1
                    m += 1
        if m == 0:
            seen[i] += area[t]
            continue
        # largest (nearest) first, stable (the one-probe route's lexsort): an insertion sort of a few entries
        if order_buf.shape[0] < m:
            order_buf = np.empty(2 * m, dtype=np.int64)
        for r in range(m):
            g = r
            while g > 0 and sub_area[order_buf[g - 1]] < sub_area[r]:
                order_buf[g] = order_buf[g - 1]
                g -= 1
            order_buf[g] = r
        for r in range(m):
            order_buf[r] = sub_row[order_buf[r]]
        while True:
            got = _subtract_one(g_uv, g_nv, frames, face, t, order_buf[:m], pool_u, pool_v, ps, pc, qs, qc, pb, qb,
                                line_a, line_b, line_c, n_line, wu, wv, du, dv)
            if got >= 0.0:
                break
            cap *= 8
            pool_u, pool_v = np.empty(16 * cap), np.empty(16 * cap)
            ps, pc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
            qs, qc = np.empty(cap, dtype=np.int64), np.empty(cap, dtype=np.int64)
            pb, qb = np.empty((cap, 4)), np.empty((cap, 4))
            wu, wv, du, dv = np.empty(cap), np.empty(cap), np.empty(cap), np.empty(cap)
        seen[i] += got
    out = np.empty(n_probes)
    for i in range(n_probes):
        out[i] = min(max(seen[i] / total[i], 0.0), 1.0) if total[i] > 0 else 1.0
    return out


@njit(**_INNER)
def _grown_rows(sub_row, sub_area, cap):
    """The per-probe-polygon occluder list with room for ``cap`` entries, contents kept."""
    new_row = np.empty(cap, dtype=np.int64)
    new_area = np.empty(cap)
    new_row[: sub_row.shape[0]] = sub_row
    new_area[: sub_area.shape[0]] = sub_area
    return new_row, new_area


@njit(**_INNER)
def _grown_polygons(uv, nv, la, lb, lc, n_line, rows):
    """The polygon arrays and their edge lines with room for ``rows`` polygons, contents kept."""
    new_uv = np.empty((rows, MAXV, 2))
    new_nv = np.empty(rows, dtype=np.int64)
    new_la, new_lb, new_lc = np.empty((rows, MAXV)), np.empty((rows, MAXV)), np.empty((rows, MAXV))
    new_nl = np.zeros(rows, dtype=np.int64)
    new_uv[: uv.shape[0]] = uv
    new_nv[: nv.shape[0]] = nv
    new_la[: la.shape[0]] = la
    new_lb[: lb.shape[0]] = lb
    new_lc[: lc.shape[0]] = lc
    new_nl[: n_line.shape[0]] = n_line
    return new_uv, new_nv, new_la, new_lb, new_lc, new_nl
