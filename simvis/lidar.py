"""A simulated rotating multi-beam lidar against the 3D boxes of a scene, with a flat ground.

Rays come from one origin (the sensor, ego frame). Column ``j`` of a pattern looks at the azimuth
``azimuth_offset + j * 2 pi / azimuth_steps`` (counter-clockwise from +x), beam ``i`` at the elevation
``elevations[i]``. Every ray returns the nearest of: the ground plane ``z = 0``, a box, an occluder, within
``max_range``; then Gaussian range noise and random drop are applied.

How it is fast. A ray is parametrised by its horizontal distance ``rho`` (its range is ``rho / cos(elev)``).
Boxes rotate only about z, so the slab test of a ray against a box splits into an interval over ``rho`` that
depends on the column only (the footprint) and one that depends on the beam only (the height:
``z = z0 + rho * tan(elev)``). Per box, only the columns inside its azimuth span and the beams inside its
elevation span (both conservative bounds) are tested, and the 2D work is one max, one min and a compare over
that block. The reference every-ray-every-box test is ``scan_reference`` (``simvis.raycast.ray_box_entry``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import IntEnum
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray

from simvis.boxes import bev_corners, check_origin_outside, to_local, validate_boxes, validate_origin
from simvis.raycast import ray_box_entry, rotate_to_local, slab_bounds, slab_interval

__all__ = [
    "BeamPattern",
    "HDL64E",
    "HDL64E_2083",
    "HDL64E_S2",
    "VLP16",
    "PATTERNS",
    "LidarScan",
    "scan",
    "scan_reference",
    "Surface",
    "SURFACE_GROUND",
    "SURFACE_BOX",
    "SURFACE_OCCLUDER",
]


class Surface(IntEnum):
    """What a lidar point lies on: the values of ``LidarScan.surface`` (``SURFACE_*`` are aliases).

    >>> int(Surface.OCCLUDER), Surface(1).name
    (2, 'BOX')
    """

    GROUND = 0
    BOX = 1
    OCCLUDER = 2


SURFACE_GROUND = Surface.GROUND
SURFACE_BOX = Surface.BOX
SURFACE_OCCLUDER = Surface.OCCLUDER


def _number(
    value,
    name: str,
    lo: float | None = None,
    hi: float | None = None,
    *,
    lo_open: bool = False,
    hi_open: bool = True,
) -> float:
    """``value`` as a float, or ``ValueError`` naming ``name`` unless it is a finite real number (not a bool)
    in the interval from ``lo`` to ``hi`` (closed or open at either end; ``None``: unbounded)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name} = {value!r}: must be a finite number")
    v = float(value)
    if not np.isfinite(v):
        raise ValueError(f"{name} = {value!r}: must be a finite number")
    below = lo is not None and (v <= lo if lo_open else v < lo)
    above = hi is not None and (v >= hi if hi_open else v > hi)
    if below or above:
        if hi is None:
            raise ValueError(f"{name} = {value!r}: must be {'>' if lo_open else '>='} {lo}")
        left = "(" if lo_open else "["
        right = ")" if hi_open else "]"
        raise ValueError(f"{name} = {value!r}: must be in {left}{lo}, {hi}{right}")
    return v


@dataclass(frozen=True)
class BeamPattern:
    """A rotating lidar's beams.

    Parameters
    ----------
    elevations_deg : beam elevations in degrees, each in (-90, 90), any order (ring ``i`` is entry ``i``).
    azimuth_steps : columns per revolution (360 deg / azimuth resolution).
    max_range : metres; returns farther than this are lost.
    noise_std : default Gaussian range noise, metres (standard deviation along the ray).
    drop_prob : default probability that a return is lost, in [0, 1).
    grazing_drop : extra drop probability ``grazing_drop * (1 - |cos incidence|)`` (weak returns at grazing
        angles), >= 0; default 0.
    range_drop : extra drop probability ``range_drop * (range / max_range) ** 2`` (weak far returns), >= 0;
        default 0. The total drop probability is clipped to [0, 1].
    azimuth_offset_deg : azimuth of column 0, degrees counter-clockwise from +x.
    name : a label.
    range_reflectivity : reflectivity-limited range, off (0) by default. When > 0, a surface of reflectivity
        ``r`` returns only within ``max_range * min(1, sqrt(r / range_reflectivity))``: the lidar equation of
        an extended diffuse target (received power ~ r / range^2) with ``max_range`` reached at reflectivity
        ``range_reflectivity`` and above. Datasheet ranges are for normal incidence; weak returns at grazing
        incidence are ``grazing_drop``'s. ``HDL64E_S2`` uses 0.576: 120 m from reflectivity 0.58 up (cars,
        foliage), 50 m on 10 % pavement, as the HDL-64E S2 datasheet states.
    """

    elevations_deg: tuple[float, ...]
    azimuth_steps: int
    max_range: float
    noise_std: float = 0.0
    drop_prob: float = 0.0
    grazing_drop: float = 0.0
    range_drop: float = 0.0
    azimuth_offset_deg: float = 0.0
    name: str = "custom"
    range_reflectivity: float = 0.0
    _cache: dict = field(default_factory=dict, init=False, repr=False, compare=False, hash=False)

    def __post_init__(self) -> None:
        try:
            elev = tuple(float(e) for e in np.asarray(self.elevations_deg, dtype=np.float64).reshape(-1))
        except (TypeError, ValueError) as exc:
            raise ValueError(f"BeamPattern.elevations_deg: not a list of numbers ({exc})") from None
        if not elev:
            raise ValueError("BeamPattern.elevations_deg: needs at least one beam")
        for i, e in enumerate(elev):
            if not np.isfinite(e) or not -90.0 < e < 90.0:
                raise ValueError(
                    f"BeamPattern.elevations_deg[{i}] = {e}: must be finite, in (-90, 90) degrees"
                )
        object.__setattr__(self, "elevations_deg", elev)
        steps = self.azimuth_steps
        if isinstance(steps, bool) or not isinstance(steps, int | np.integer) or steps < 1:
            raise ValueError(f"BeamPattern.azimuth_steps = {steps!r}: must be an integer >= 1")
        object.__setattr__(self, "azimuth_steps", int(steps))
        _number(self.max_range, "BeamPattern.max_range", 0.0, lo_open=True)
        _number(self.azimuth_offset_deg, "BeamPattern.azimuth_offset_deg")
        _number(self.drop_prob, "BeamPattern.drop_prob", 0.0, 1.0)
        for key in ("noise_std", "grazing_drop", "range_drop"):
            _number(getattr(self, key), f"BeamPattern.{key}", 0.0)
        _number(self.range_reflectivity, "BeamPattern.range_reflectivity", 0.0, 1.0, hi_open=False)

    @property
    def num_beams(self) -> int:
        return len(self.elevations_deg)

    @property
    def num_rays(self) -> int:
        return self.num_beams * self.azimuth_steps

    @cached_property
    def elevations(self) -> NDArray[np.float64]:
        """Beam elevations in radians, shape (E,), in ring order."""
        return np.radians(np.asarray(self.elevations_deg, dtype=np.float64))

    @cached_property
    def azimuths(self) -> NDArray[np.float64]:
        """Column azimuths in radians, shape (A,)."""
        return np.radians(self.azimuth_offset_deg) + np.arange(self.azimuth_steps) * (
            2 * np.pi / self.azimuth_steps
        )

    def directions(self) -> NDArray[np.float64]:
        """Unit ray directions, shape (E, A, 3), ring-major."""
        e, a = self.elevations[:, None], self.azimuths[None, :]
        return np.stack(
            [np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.broadcast_to(np.sin(e), (len(e), a.shape[1]))],
            -1,
        )


def _upper_lower(
    n_up: int, up: tuple[float, float], n_low: int, low: tuple[float, float]
) -> tuple[float, ...]:
    return tuple(np.concatenate([np.linspace(*up, n_up), np.linspace(*low, n_low)]).round(4).tolist())


HDL64E = BeamPattern(
    elevations_deg=_upper_lower(32, (2.0, -8.33), 32, (-8.83, -24.9)),
    azimuth_steps=1800,
    max_range=120.0,
    noise_std=0.02,
    drop_prob=0.05,
    name="HDL-64E",
)
"""Velodyne HDL-64E-like: 64 beams from +2 to -24.9 deg (upper block 1/3 deg, lower ~1/2 deg), 0.2 deg
azimuth (1800 columns), 120 m, 2 cm noise, 5 % drop."""

HDL64E_2083 = BeamPattern(
    elevations_deg=HDL64E.elevations_deg,
    azimuth_steps=2083,
    max_range=120.0,
    noise_std=0.02,
    drop_prob=0.05,
    name="HDL-64E-2083",
)
"""HDL-64E with KITTI's ~0.173 deg azimuth resolution (2083 columns)."""

VLP16 = BeamPattern(
    elevations_deg=tuple(np.linspace(-15.0, 15.0, 16).tolist()),
    azimuth_steps=1800,
    max_range=100.0,
    noise_std=0.03,
    drop_prob=0.05,
    name="VLP-16",
)
"""Velodyne VLP-16-like: 16 beams, +-15 deg, 2 deg spacing, 0.2 deg azimuth, 100 m, 3 cm noise, 5 % drop."""

#: Vertical corrections (radians) of the 64 lasers of one HDL-64E S2, in laser-id order, from its public
#: calibration file (the ROS velodyne driver's ``velodyne_pointcloud/params/64e_utexas.yaml``, BSD licence):
#: irregular elevations from +2.02 to -24.71 deg, the upper block's lasers 0-31 and the lower block's 32-63
#: interleaved.
HDL64E_S2_VERT_CORRECTION_RAD = (
    -0.124932751059532, -0.118993431329727, 0.0055470340885222, 0.0114863449707627, -0.113056324422359,
    -0.107121199369431, -0.148716226220131, -0.142765983939171, -0.101187855005264, -0.0952560678124428,
    -0.136818811297417, -0.130874469876289, -0.05375986546278, -0.0478330813348293, -0.0893256440758705,
    -0.0833963677287102, -0.0419059917330742, -0.035978376865387, -0.0774680152535439, -0.0715404152870178,
    -0.0300500374287367, -0.024120757356286, -0.0656133219599724, -0.0596865378320217, 0.0174280721694231,
    0.0233724191784859, -0.0181903336197138, -0.0122585473582149, 0.0293195936828852, 0.0352698266506195,
    -0.00632520206272602, -0.000390077300835401, -0.396850973367691, -0.387918144464493, -0.200955957174301,
    -0.192023113369942, -0.378992766141891, -0.370074152946472, -0.43128889799118, -0.423701733350754,
    -0.361161530017853, -0.352254241704941, -0.414742022752762, -0.405792057514191, -0.28999200463295,
    -0.281101644039154, -0.343351542949677, -0.334452718496323, -0.272210210561752, -0.26331701874733,
    -0.323895305395126, -0.316663861274719, -0.254421383142471, -0.245522528886795, -0.307772427797318,
    -0.298882067203522, -0.183082059025764, -0.17413204908371, -0.236619830131531, -0.22771255671978,
    -0.16517236828804, -0.156202226877213, -0.218799933791161, -0.209881335496902,
)

HDL64E_S2 = BeamPattern(
    elevations_deg=tuple(np.degrees(HDL64E_S2_VERT_CORRECTION_RAD).round(4).tolist()),
    azimuth_steps=1800,
    max_range=120.0,
    noise_std=0.02,
    drop_prob=0.05,
    range_reflectivity=0.576,
    name="HDL-64E-S2",
)
"""A real HDL-64E S2: its calibrated per-laser elevations (ring ``i`` is laser id ``i``) and its datasheet's
reflectivity-limited range (120 m for cars and foliage, 50 m for pavement of 10 % reflectivity); 0.2 deg
azimuth, 2 cm noise, 5 % drop. Per-laser azimuth offsets and the two blocks' height difference are not
modelled."""

PATTERNS = {"hdl64e": HDL64E, "hdl64e-2083": HDL64E_2083, "hdl64e-s2": HDL64E_S2, "vlp16": VLP16}


class LidarScan:
    """One lidar sweep; all arrays have one row per returned point, ordered by (elevation, column).

    points : (P, 3) float32, ego frame, metres (noise included).
    box_index : (P,) int32, row of ``boxes`` hit, -1 for the ground or an occluder.
    intensity : (P,) float32 in [0, 1]: reflectivity x |cos(incidence angle)|.

    Computed on first access (cached):

    surface : (P,) int8, ``SURFACE_GROUND`` (0), ``SURFACE_BOX`` (1) or ``SURFACE_OCCLUDER`` (2).
    occluder_index : (P,) int32, row of ``occluders`` hit, -1 otherwise.
    ring : (P,) int16, beam index into the pattern's ``elevations_deg``.
    column : (P,) int32, azimuth column.
    ranges : (P,) float32, measured range from the sensor (noise included), metres.
    """

    def __init__(self, points, box_index, intensity, *, origin, hit, n_boxes, within, prep) -> None:
        self.points: NDArray[np.float32] = points
        self.box_index: NDArray[np.int32] = box_index
        self.intensity: NDArray[np.float32] = intensity
        self._origin, self._hit, self._n_boxes, self._within, self._prep = origin, hit, n_boxes, within, prep

    def __len__(self) -> int:
        return len(self.points)

    def __repr__(self) -> str:
        return f"LidarScan({len(self)} points, {int((self.box_index >= 0).sum())} on boxes)"

    @cached_property
    def surface(self) -> NDArray[np.int8]:
        out = (self._hit >= 0).astype(np.int8)
        out += self._hit >= self._n_boxes
        return out

    @cached_property
    def occluder_index(self) -> NDArray[np.int32]:
        return np.where(self._hit >= self._n_boxes, self._hit - self._n_boxes, -1).astype(np.int32)

    @cached_property
    def ring(self) -> NDArray[np.int16]:
        return self._prep.ring_grid[self._within]

    @cached_property
    def column(self) -> NDArray[np.int32]:
        return self._prep.col_grid[self._within]

    @cached_property
    def ranges(self) -> NDArray[np.float32]:
        return np.linalg.norm(self.points - self._origin.astype(np.float32), axis=1)


class _Prepared:
    """Per-pattern arrays in ascending-elevation order, and (E, A) grids for gathering points (cached)."""

    def __init__(self, pattern: BeamPattern) -> None:
        elev = pattern.elevations
        order = np.argsort(elev, kind="stable")  # sorted beam -> ring
        e = elev[order]
        self.tan, self.cos, self.sin = np.tan(e), np.cos(e), np.sin(e)
        self.abs_sin = np.abs(self.sin)
        az = pattern.azimuths
        self.ca, self.sa = np.cos(az), np.sin(az)
        self.step = 2 * np.pi / pattern.azimuth_steps
        self.offset = np.radians(pattern.azimuth_offset_deg)
        # a ray's return counts if its range rho / cos(elev) is within max_range: rho <= rho_limit, (E, 1)
        self.rho_limit = (pattern.max_range * self.cos)[:, None]
        self.range_scale32 = (1.0 / (self.cos * pattern.max_range)).astype(np.float32)  # rho -> range / max
        E, A = len(e), pattern.azimuth_steps
        f32 = np.float32
        self.ca_grid = np.broadcast_to(self.ca.astype(f32), (E, A)).copy()
        self.sa_grid = np.broadcast_to(self.sa.astype(f32), (E, A)).copy()
        self.tan_grid = np.broadcast_to(self.tan.astype(f32)[:, None], (E, A)).copy()
        self.cos_grid = np.broadcast_to(self.cos.astype(f32)[:, None], (E, A)).copy()
        self.ring_grid = np.broadcast_to(order.astype(np.int16)[:, None], (E, A)).copy()
        self.col_grid = np.broadcast_to(np.arange(A, dtype=np.int32), (E, A)).copy()


def _prepared(pattern: BeamPattern) -> _Prepared:
    prep = pattern._cache.get("prepared")
    if prep is None:
        prep = pattern._cache["prepared"] = _Prepared(pattern)
    return prep


def _check_scene(
    boxes, origin, occluders, pattern, reflectivity, ground_reflectivity, occluder_reflectivity, ego_box=None
):
    """Validate the scene arguments shared by ``scan`` and ``scan_reference``.

    Returns the boxes (N, 7), the occluders (M, 7) with the ego's box appended last when given, the origin
    (3,), and the reflectivity of each box, then of each occluder (the ego's: the occluders'), then of the
    ground (N + M + 1,) float32 (the ground is hit id -1: the last entry).
    """
    if not isinstance(pattern, BeamPattern):
        raise ValueError(
            f"pattern: expected a BeamPattern (e.g. simvis.lidar.HDL64E), got {type(pattern).__name__}"
        )
    b = validate_boxes(boxes, "boxes")
    occ = validate_boxes([] if occluders is None else occluders, "occluders")
    o = validate_origin(origin)
    if not o[2] > 0:
        raise ValueError(f"origin: z = {o[2]} must be above the ground plane z = 0")
    check_origin_outside(b, o, "boxes")
    check_origin_outside(occ, o, "occluders")
    if ego_box is not None:
        ego = validate_boxes([ego_box] if np.ndim(ego_box) == 1 else ego_box, "ego_box")  # one row or (1, 7)
        if len(ego) != 1:
            raise ValueError(f"ego_box: expected one box [x, y, z, dx, dy, dz, heading], got {len(ego)}")
        check_origin_outside(ego, o, "ego_box")
        occ = np.concatenate([occ, ego])
    refl = _reflectivity(reflectivity, len(b))
    gr = _number(ground_reflectivity, "ground_reflectivity", 0.0, 1.0, hi_open=False)
    orf = _number(occluder_reflectivity, "occluder_reflectivity", 0.0, 1.0, hi_open=False)
    refl_ext = np.concatenate([refl, np.full(len(occ), orf), [gr]]).astype(np.float32)
    return b, occ, o, refl_ext


def _reflectivity(reflectivity, n: int) -> NDArray[np.float64]:
    if reflectivity is None:
        return np.full(n, 0.6)
    try:
        r = np.asarray(reflectivity, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"reflectivity: not numbers ({exc})") from None
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise ValueError(f"reflectivity: expected a number or shape ({n},) (one per box), got {r.shape}")
    bad = ~(np.isfinite(r) & (r >= 0) & (r <= 1))
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ValueError(f"reflectivity[{i}] = {r[i]}: must be in [0, 1]")
    return r


def _cast(all_boxes, o, pattern, prep):
    """Nearest hit per ray, (E, A) grids in ascending-elevation order: horizontal distance ``rho`` (inf: no
    return), hit id (-1 ground, else row of ``all_boxes``) and |cos incidence| (float32)."""
    E, A = len(prep.tan), pattern.azimuth_steps
    with np.errstate(divide="ignore"):
        rho_ground = np.where(prep.tan < 0, o[2] / -prep.tan, np.inf)
    rho = np.repeat(rho_ground[:, None], A, axis=1)
    ids = np.full((E, A), -1, dtype=np.int32)
    inten = np.repeat(prep.abs_sin.astype(np.float32)[:, None], A, axis=1)  # |cos incidence| on the ground
    M = len(all_boxes)
    if M == 0:
        return rho, ids, inten
    b = all_boxes
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    o_local = to_local(o, b)  # (M, 3): the origin in each box's frame
    ox, oy = o_local[:, 0], o_local[:, 1]
    hx, hy = 0.5 * b[:, 3], 0.5 * b[:, 4]
    zlo, zhi = b[:, 2] - 0.5 * b[:, 5] - o[2], b[:, 2] + 0.5 * b[:, 5] - o[2]  # relative to the sensor
    rho_min = np.hypot(np.maximum(np.abs(ox) - hx, 0.0), np.maximum(np.abs(oy) - hy, 0.0))
    rho_max = np.hypot(np.abs(ox) + hx, np.abs(oy) + hy)
    # azimuth span: the footprint is convex and (if rho_min > 0) does not contain the origin, so it lies in
    # a wedge narrower than pi around its centre's azimuth; the corners give the wedge's edges exactly
    corners = bev_corners(b)  # (M, 4, 2)
    a_c = np.arctan2(b[:, 1] - o[1], b[:, 0] - o[0])
    a_k = np.arctan2(corners[..., 1] - o[1], corners[..., 0] - o[0])
    rel = (a_k - a_c[:, None] + np.pi) % (2 * np.pi) - np.pi
    j0 = np.floor((a_c + rel.min(1) - prep.offset) / prep.step).astype(np.int64) - 1
    j1 = np.ceil((a_c + rel.max(1) - prep.offset) / prep.step).astype(np.int64) + 1
    full = (rho_min <= 1e-9) | (j1 - j0 + 1 >= A)
    # elevation span (as tan), conservative: the highest point is on the top face at the nearest horizontal
    # distance if the top is above the sensor (else at the farthest), the lowest likewise on the bottom
    with np.errstate(divide="ignore", invalid="ignore"):
        t_hi = np.where(zhi > 0, zhi / rho_min, zhi / rho_max)
        t_lo = np.where(zlo < 0, zlo / rho_min, zlo / rho_max)
    b0 = np.maximum(np.searchsorted(prep.tan, t_lo, "left") - 1, 0)
    b1 = np.minimum(np.searchsorted(prep.tan, t_hi, "right") + 1, E)
    live = np.flatnonzero((rho_min <= pattern.max_range) & (b1 > b0))
    if len(live) == 0:
        return rho, ids, inten
    # per beam (all boxes at once, (L, E)): the height interval in horizontal distance, zlo <= z0 + rho tan e
    # <= zhi, restricted to the conservative elevation span [b0, b1); the kept beams of a box are contiguous
    glo, ghi = slab_interval(zlo[live, None], zhi[live, None], prep.tan[None])
    beam = np.arange(E)
    kb = (glo <= ghi) & (ghi >= 0) & (beam >= b0[live, None]) & (beam < b1[live, None])
    any_b = kb.any(1)
    first = np.argmax(kb, axis=1)
    last = E - 1 - np.argmax(kb[:, ::-1], axis=1)
    # per column (ragged over the boxes' azimuth spans, all boxes at once): the footprint interval
    n_cols = np.where(full[live], A, j1[live] - j0[live] + 1)
    start = np.where(full[live], 0, j0[live])
    offs = np.concatenate([[0], np.cumsum(n_cols)])
    k_of = np.repeat(np.arange(len(live)), n_cols)
    cols = (np.arange(offs[-1]) - np.repeat(offs[:-1] - start, n_cols)) % A
    m_of = live[k_of]
    cm, sm = c[m_of], s[m_of]
    # horizontal ray direction in the box frame: to_local's rotation, written out because the (column, box)
    # pairs here are ragged (each box's own azimuth span), not the all-pairs product to_local computes
    u = prep.ca[cols] * cm + prep.sa[cols] * sm
    v = prep.sa[cols] * cm - prep.ca[cols] * sm
    lx, fx = slab_interval(-hx[m_of] - ox[m_of], hx[m_of] - ox[m_of], u)
    ly, fy = slab_interval(-hy[m_of] - oy[m_of], hy[m_of] - oy[m_of], v)
    lo = np.maximum(lx, ly)
    hi = np.minimum(fx, fy)
    keep = (lo <= hi) & (hi >= 0) & any_b[k_of]
    # |cos incidence| / cos(elevation) on the side face entered (x or y slab), per column
    hcos = np.where(lx >= ly, np.abs(u), np.abs(v))
    cols, lo, hi, hcos, k_of = cols[keep], lo[keep], hi[keep], hcos[keep], k_of[keep]
    offs = np.searchsorted(k_of, np.arange(len(live) + 1))
    for k in np.flatnonzero(offs[1:] > offs[:-1]):
        a, b = offs[k], offs[k + 1]
        ck, lk, hk = cols[a:b], lo[a:b], hi[a:b]
        rows = slice(first[k], last[k] + 1)
        gl, gh = glo[k, rows, None], ghi[k, rows, None]
        entry = np.maximum(gl, lk)
        cur = rho[rows, ck]
        better = (entry <= np.minimum(gh, hk)) & (entry < cur)
        if not better.any():
            continue
        rho[rows, ck] = np.where(better, np.maximum(entry, 0.0), cur)
        sub = ids[rows, ck]
        sub[better] = live[k]
        ids[rows, ck] = sub
        cos_inc = np.where(gl > lk, prep.abs_sin[rows, None], prep.cos[rows, None] * hcos[a:b])
        sub = inten[rows, ck]
        sub[better] = cos_inc[better]
        inten[rows, ck] = sub
    return rho, ids, inten


def _reference_cast(all_boxes, o, pattern, prep):
    """Same output as ``_cast`` from the every-ray-every-box 3D slab test (slow); the intensity from the face
    entered: the slab whose entry parameter is the largest (a ray parallel to a slab never enters it)."""
    E, A = len(prep.tan), pattern.azimuth_steps
    d = np.stack(
        [
            prep.cos[:, None] * prep.ca[None],
            prep.cos[:, None] * prep.sa[None],
            np.repeat(prep.sin[:, None], A, 1),
        ],
        -1,
    ).reshape(-1, 3)
    with np.errstate(divide="ignore"):
        t_ground = np.where(d[:, 2] < 0, o[2] / -d[:, 2], np.inf)
    t_all = np.concatenate([t_ground[:, None], ray_box_entry(o, d, all_boxes)], axis=1)
    k = np.argmin(t_all, axis=1)
    t = t_all[np.arange(len(d)), k]
    ids = k - 1
    inten = np.abs(d[:, 2])
    on = np.flatnonzero((ids >= 0) & np.isfinite(t))
    for m in np.unique(ids[on]):  # per box hit: the rays' directions in its frame and the slab they enter last
        rays = on[ids[on] == m]
        box = all_boxes[m : m + 1]
        lo, hi = slab_bounds(o, box)
        dl = rotate_to_local(d[rays], box)[0]
        t_enter, _ = slab_interval(lo, hi, dl)
        face = np.argmax(t_enter, axis=1)  # ties: x, then y, then z (as ``_cast``)
        inten[rays] = np.abs(dl[np.arange(len(rays)), face])
    rho = (t * np.repeat(prep.cos, A)).reshape(E, A)  # horizontal distance
    return rho, ids.reshape(E, A).astype(np.int32), inten.reshape(E, A).astype(np.float32)


def _finish(
    rho, ids, cos_inc, refl_ext, n_boxes, o, pattern, prep, rng, noise_std, drops, range_refl=0.0, ego_id=None
) -> LidarScan:
    """Turn the nearest hits into points: range limit, drop, noise; compresses precomputed grids (few fresh
    arrays: allocating memory is a large share of the time here). ``refl_ext``: reflectivity of each object,
    then of the ground (id -1); ``drops``: (drop_prob, grazing_drop, range_drop); ``range_refl``: the
    reflectivity-limited range's reference (0: off); ``ego_id``: the hit id of the ego's body, whose returns
    are removed."""
    drop_prob, grazing_drop, range_drop = drops
    if range_refl > 0:
        reach = np.minimum(1.0, np.sqrt(refl_ext.astype(np.float64) / range_refl))  # share of max_range
        within = rho <= prep.rho_limit * reach[ids]
    else:
        within = rho <= prep.rho_limit
    if ego_id is not None:
        within &= ids != ego_id  # self-returns: a real sensor filters them out
    gen = np.random.default_rng(rng) if (noise_std > 0 or max(drops) > 0) else None
    if max(drops) > 0:
        u = gen.random(rho.shape, dtype=np.float32)
        if grazing_drop > 0 or range_drop > 0:
            p = np.full(rho.shape, np.float32(drop_prob), dtype=np.float32)
            if grazing_drop > 0:
                p += np.float32(grazing_drop) * (np.float32(1) - cos_inc)
            if range_drop > 0:
                with np.errstate(invalid="ignore", over="ignore"):
                    rr = (
                        np.minimum(rho, 2 * pattern.max_range).astype(np.float32)
                        * prep.range_scale32[:, None]
                    )
                p += np.float32(range_drop) * rr * rr
            within &= u >= p
        else:
            within &= u >= np.float32(drop_prob)
    r = rho[within].astype(np.float32)  # horizontal distance
    hit = ids[within]
    intensity = cos_inc[within]
    intensity *= refl_ext[hit]
    points = np.empty((len(r), 3), dtype=np.float32)
    if noise_std > 0:  # Gaussian noise along the ray; in horizontal distance it is scaled by cos(elevation)
        cos_e = prep.cos_grid[within]
        noise = gen.standard_normal(len(r), dtype=np.float32)
        noise *= np.float32(noise_std)
        np.multiply(noise, cos_e, out=cos_e)
        r += cos_e
        del noise, cos_e
        np.maximum(r, 0.0, out=r)
    np.multiply(r, prep.ca_grid[within], out=points[:, 0])
    np.multiply(r, prep.sa_grid[within], out=points[:, 1])
    np.multiply(r, prep.tan_grid[within], out=points[:, 2])
    for axis in range(3):
        if o[axis] != 0:
            points[:, axis] += np.float32(o[axis])
    box_index = hit if len(hit) == 0 or hit.max() < n_boxes else np.where(hit >= n_boxes, -1, hit)
    return LidarScan(
        points, box_index, intensity, origin=o, hit=hit, n_boxes=n_boxes, within=within, prep=prep
    )


def _check_rng(rng):
    if rng is None or isinstance(rng, np.random.Generator):
        return rng
    if isinstance(rng, int | np.integer) and not isinstance(rng, bool) and rng >= 0:
        return int(rng)
    raise ValueError(f"rng: expected None, a non-negative int seed or a numpy.random.Generator, got {rng!r}")


def scan(
    boxes: ArrayLike,
    origin: ArrayLike,
    *,
    occluders: ArrayLike | None = None,
    pattern: BeamPattern = HDL64E,
    rng: np.random.Generator | int | None = None,
    noise_std: float | None = None,
    drop_prob: float | None = None,
    grazing_drop: float | None = None,
    range_drop: float | None = None,
    reflectivity: ArrayLike | float | None = None,
    ground_reflectivity: float = 0.3,
    occluder_reflectivity: float = 0.4,
    range_reflectivity: float | None = None,
    ego_box: ArrayLike | None = None,
) -> LidarScan:
    """Simulate one lidar sweep of a scene of boxes over a flat ground.

    Parameters
    ----------
    boxes : (N, 7) boxes ``[x, y, z, dx, dy, dz, heading]`` in the ego frame (metres, radians).
    origin : (3,) sensor position in the ego frame, normally ``(0, 0, sensor_height)``; z > 0 (the ground is
        the plane z = 0) and outside every box and occluder.
    occluders : (M, 7) static boxes that block rays; their points have ``box_index = -1``.
    pattern : the beams (``HDL64E`` default, ``VLP16``, or a ``BeamPattern``).
    rng : seed or Generator for the noise and the drop; ``None`` draws fresh entropy.
    noise_std : Gaussian range noise in metres (``None``: ``pattern.noise_std``).
    drop_prob : probability that a return is lost (``None``: ``pattern.drop_prob``).
    grazing_drop, range_drop : extra drop at grazing incidence and long range (``None``: the pattern's; see
        ``BeamPattern``).
    reflectivity : per box (N,) or one number in [0, 1] (default 0.6); ground and occluders have their own.
    range_reflectivity : reflectivity-limited range (``None``: the pattern's, off in all but ``HDL64E_S2``; 0
        switches it off); see ``BeamPattern``.
    ego_box : the ego's own body, one box (ego frame) below or beside the sensor, not containing it (default
        none). It blocks the rays that meet it, the low beams above a roof-mounted sensor's car, and those rays
        return nothing (a real sensor filters its self-returns).

    Returns
    -------
    LidarScan with ``points`` (P, 3), ``box_index`` (P,), ``surface``, ``intensity``, ``ring``, ``column``,
    ``ranges``, ``occluder_index``.

    Examples
    --------
    A car 20 m ahead, the sensor 1.8 m above the ground, an exact sweep (no noise, no drop):

    >>> import numpy as np
    >>> car = np.array([[20.0, 0.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    >>> s = scan(car, (0.0, 0.0, 1.8), noise_std=0, drop_prob=0)
    >>> s
    LidarScan(99031 points, 496 on boxes)
    >>> round(float(s.points[s.box_index == 0, 0].min()), 4)  # its rear face (float32 points)
    17.75
    >>> np.bincount(s.surface).tolist()  # points on the ground, on the box
    [98535, 496]
    """
    b, occ, o, refl_ext = _check_scene(
        boxes, origin, occluders, pattern, reflectivity, ground_reflectivity, occluder_reflectivity, ego_box
    )
    rr = pattern.range_reflectivity if range_reflectivity is None else _number(
        range_reflectivity, "range_reflectivity", 0.0, 1.0, hi_open=False
    )
    noise = pattern.noise_std if noise_std is None else _number(noise_std, "noise_std", 0.0)
    drop = pattern.drop_prob if drop_prob is None else _number(drop_prob, "drop_prob", 0.0, 1.0)
    graze = pattern.grazing_drop if grazing_drop is None else _number(grazing_drop, "grazing_drop", 0.0)
    far = pattern.range_drop if range_drop is None else _number(range_drop, "range_drop", 0.0)
    rng = _check_rng(rng)
    prep = _prepared(pattern)
    all_boxes = np.concatenate([b, occ]) if len(occ) else b
    rho, ids, cos_inc = _cast(all_boxes, o, pattern, prep)
    ego_id = len(all_boxes) - 1 if ego_box is not None else None
    return _finish(
        rho, ids, cos_inc, refl_ext, len(b), o, pattern, prep, rng, noise, (drop, graze, far), rr, ego_id
    )


def scan_reference(
    boxes: ArrayLike,
    origin: ArrayLike,
    *,
    occluders: ArrayLike | None = None,
    pattern: BeamPattern = HDL64E,
    reflectivity: ArrayLike | float | None = None,
    ground_reflectivity: float = 0.3,
    occluder_reflectivity: float = 0.4,
    range_reflectivity: float | None = None,
    ego_box: ArrayLike | None = None,
) -> LidarScan:
    """The exact (noise-free, no drop) sweep by the brute-force 3D slab test of every ray against every box.

    Slow (about a second for 64 x 1800 rays and 50 boxes); the reference for tests and benchmarks of ``scan``.
    """
    b, occ, o, refl_ext = _check_scene(
        boxes, origin, occluders, pattern, reflectivity, ground_reflectivity, occluder_reflectivity, ego_box
    )
    rr = pattern.range_reflectivity if range_reflectivity is None else _number(
        range_reflectivity, "range_reflectivity", 0.0, 1.0, hi_open=False
    )
    prep = _prepared(pattern)
    all_boxes = np.concatenate([b, occ]) if len(occ) else b
    rho, ids, cos_inc = _reference_cast(all_boxes, o, pattern, prep)
    ego_id = len(all_boxes) - 1 if ego_box is not None else None
    return _finish(
        rho, ids, cos_inc, refl_ext, len(b), o, pattern, prep, None, 0.0, (0.0, 0.0, 0.0), rr, ego_id
    )
