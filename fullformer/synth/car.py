"""Procedural cars in the style of ShapeNetCore v2 (synset 02958343).

Build frame (metres): y up, ground at y = 0, length along z from the rear bumper (z = 0) to the front
bumper (z = L), x across (|x| <= W/2). :func:`~fullformer.synth.model.finalize` later rotates the front to
-z and normalises to unit bbox diagonal.

Hull: a thin, single-sided *open* shell lofted through cross-sections ("stations") along z. Each station
is a closed loop: flat floor, rounded lower corners, vertical flanks up to the belt line, a greenhouse
band tapering inwards up to the roof edge and a crowned roof. The top and bottom of the side profile
(``y_top(z)``, ``y_bot(z)``) come from a per-style polygon (sedan / hatchback / pickup / van) smoothed
with a Gaussian (rounded corners); wheel arches raise the floor around both axles; plan-view corners are
rounded. Both ends are fan-capped.

Windows are sets of hull cells (windscreen, rear window, 1-3 side windows per side, pillars in between):
``windows="open"`` deletes those cells (real holes; rays through them escape), ``windows="glazed"`` moves
them into separate ``glass_*`` parts with their own (coincident) vertices, so the glass fills the opening
exactly.

Interior (optional): ``dashboard`` (extruded profile under the windscreen), ``steering_*`` (torus rim,
spokes, column) and 1-3 seat rows (``seat_r<row>_<pos>_<piece>``: cushion / back / headrest / bolsters;
bucket, plain or bench). Every interior vertex is verified to be strictly inside the hull (at least
``INTERIOR_MARGIN`` metres from it); parts that do not fit are shrunk, then dropped.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .model import PartBuilder, SynthModel, apply_defects, finalize
from .primitives import (
    box,
    cylinder,
    extrude_polygon,
    loft,
    rotation_matrix,
    signed_volume,
    smooth_curve,
    torus,
)

BODY_STYLES = ("sedan", "hatchback", "pickup", "van")
STYLE_P = (0.35, 0.30, 0.15, 0.20)
#: minimum clearance (metres) between any interior vertex and the hull surface.
INTERIOR_MARGIN = 0.015
INTERIOR_PREFIXES = ("seat", "dashboard", "steering")
#: clearance (metres) the dashboard and seats keep from the hull sides / floor when they are sized.
_INTERIOR_GAP = 0.05
#: Gaussian sigma (metres, along z) that rounds the corners of the side profile.
_SIGMA = 0.035
#: distance (metres, along z) windscreen / rear window cells keep from the profile's glazing points.
_WINDOW_EDGE = 0.06

# Side-profile polygons: (z / L from the rear, y / H). Named indices mark glazing boundaries:
# ws0 windscreen base, ws1 roof front, rw0/rw1 rear window bottom/top (None: no rear window).
_PROFILES = {
    "sedan": dict(
        pts=[(0.0, .42), (0.015, .58), (0.06, .63), (0.20, .655), (0.36, .97), (0.40, 1.0), (0.60, 1.0),
             (0.64, .97), (0.78, .665), (0.95, .60), (0.99, .52), (1.0, .40)],
        ws0=8, ws1=7, rw0=3, rw1=4, belt=.655, side_windows=(2,)),
    "hatchback": dict(
        pts=[(0.0, .42), (0.012, .62), (0.04, .72), (0.10, .95), (0.14, 1.0), (0.56, 1.0), (0.60, .97),
             (0.74, .66), (0.95, .59), (0.99, .52), (1.0, .40)],
        ws0=7, ws1=6, rw0=2, rw1=3, belt=.65, side_windows=(2, 3)),
    "pickup": dict(
        pts=[(0.0, .40), (0.01, .52), (0.03, .54), (0.36, .55), (0.375, .95), (0.39, 1.0), (0.62, 1.0),
             (0.64, .97), (0.72, .66), (0.95, .62), (0.99, .55), (1.0, .42)],
        ws0=8, ws1=7, rw0=None, rw1=None, belt=.57, side_windows=(1, 2)),
    "van": dict(
        pts=[(0.0, .35), (0.01, .85), (0.03, .97), (0.05, 1.0), (0.76, 1.0), (0.80, .95), (0.90, .62),
             (0.97, .56), (0.995, .48), (1.0, .36)],
        ws0=6, ws1=5, rw0=None, rw1=None, belt=.55, side_windows=(2, 3)),
}
_DIMS = {  # length, height, width (metres), wheel radius, ground clearance, wheelbase / L
    "sedan": ((4.2, 5.0), (1.38, 1.50), (1.72, 1.90), (0.30, 0.34), (0.13, 0.17), (0.57, 0.61)),
    "hatchback": ((3.7, 4.4), (1.42, 1.56), (1.65, 1.82), (0.29, 0.33), (0.13, 0.17), (0.60, 0.65)),
    "pickup": ((5.0, 5.8), (1.75, 1.95), (1.85, 2.05), (0.36, 0.40), (0.22, 0.28), (0.58, 0.63)),
    "van": ((4.6, 5.4), (1.85, 2.10), (1.85, 2.05), (0.34, 0.38), (0.16, 0.20), (0.58, 0.64)),
}
_ROW_P = {"sedan": (0.3, 0.7, 0.0), "hatchback": (0.3, 0.7, 0.0), "pickup": (0.5, 0.5, 0.0),
          "van": (0.15, 0.3, 0.55)}

_PAINTS = [(0.8, 0.1, 0.1), (0.1, 0.2, 0.6), (0.85, 0.85, 0.85), (0.1, 0.1, 0.1), (0.6, 0.6, 0.62),
           (0.9, 0.8, 0.2), (0.2, 0.45, 0.25), (0.95, 0.95, 0.95), (0.45, 0.25, 0.15)]


def _u(rng, lo_hi):
    return float(rng.uniform(*lo_hi))


class _Hull:
    """The lofted hull: station z's, loops and derived quantities (all metres, build frame)."""

    def __init__(self, z, y_bot, y_top, y_sh, half_w, taper, crown, segs):
        nb, ncn, ns, ng, nr = segs
        self.segs = segs
        self.z = z
        self.y_bot, self.y_top, self.y_sh = y_bot, y_top, y_sh
        nz = len(z)
        rb = np.minimum(0.09, 0.3 * (y_sh - y_bot))  # lower-corner radius
        wr = half_w * (1.0 - taper)  # roof-edge half width
        g = np.maximum(y_top - y_sh, 0.0)
        cr = np.minimum(crown, 0.5 * g)  # roof crown (flat bonnet/boot where there is no greenhouse)
        cols = []
        # bottom (x: 0 -> W - rb at y_bot)
        t = np.linspace(0, 1, nb + 1)[None, :]
        cols.append(((half_w - rb)[:, None] * t, np.repeat(y_bot[:, None], nb + 1, 1)))
        # lower corner arc (-90 deg -> 0)
        a = np.linspace(-np.pi / 2, 0, ncn + 1)[None, 1:]
        cols.append(((half_w - rb)[:, None] + rb[:, None] * np.cos(a), (y_bot + rb)[:, None] + rb[:, None] * np.sin(a)))
        # flank (x = W, y_bot + rb -> y_sh)
        t = np.linspace(0, 1, ns + 1)[None, 1:]
        cols.append((np.repeat(half_w[:, None], ns, 1), (y_bot + rb)[:, None] + (y_sh - y_bot - rb)[:, None] * t))
        # greenhouse band ((W, y_sh) -> (W_r, y_top - crown))
        t = np.linspace(0, 1, ng + 1)[None, 1:]
        cols.append((half_w[:, None] + (wr - half_w)[:, None] * t, y_sh[:, None] + (y_top - cr - y_sh)[:, None] * t))
        # roof ((W_r, y_top - crown) -> (0, y_top))
        t = np.linspace(0, 1, nr + 1)[None, 1:]
        xr = wr[:, None] * (1 - t)
        cols.append((xr, y_top[:, None] - cr[:, None] * (1 - t) ** 2))
        hx = np.concatenate([c[0] for c in cols], axis=1)
        hy = np.concatenate([c[1] for c in cols], axis=1)
        self.n_half = hx.shape[1]  # vertices bottom-centre .. top-centre
        self.k_band = nb + ncn + ns  # first band vertex
        self.k_roof = self.k_band + ng  # first roof vertex (roof edge)
        # full loop: right half up, left half down (CCW seen from +z)
        lx = np.concatenate([hx, -hx[:, -2:0:-1]], axis=1)
        ly = np.concatenate([hy, hy[:, -2:0:-1]], axis=1)
        self.nc = lx.shape[1]
        self.loop2d = np.stack([lx, ly], axis=-1)  # (nz, nc, 2)
        self.half2d = np.stack([hx, hy], axis=-1)  # (nz, n_half, 2)
        loops = np.concatenate([self.loop2d, np.repeat(z[:, None, None], self.nc, 1)], axis=-1)
        self.mesh = loft(loops)
        if signed_volume(*self.mesh) < 0:  # construction is CCW; guard anyway
            self.mesh = (self.mesh[0], self.mesh[1][:, ::-1].copy())
        self.g = g
        self.nz = nz

    # --- cells -> faces
    def cell_faces(self, i_cells: np.ndarray, k_cells: np.ndarray, both_sides: bool = True) -> np.ndarray:
        """Face ids of the hull cells at station intervals ``i_cells`` x half-loop cells ``k_cells``
        (k = segment between half vertices k and k+1), mirrored onto the left side when ``both_sides``."""
        I, K = np.meshgrid(i_cells, k_cells, indexing="ij")
        cs = [K.ravel()]
        if both_sides:
            cs.append(self.nc - 1 - K.ravel())
        ids = []
        for c in cs:
            cell = I.ravel() * self.nc + c
            ids += [2 * cell, 2 * cell + 1]
        return np.unique(np.concatenate(ids))

    def station_cells(self, z0: float, z1: float) -> np.ndarray:
        """Station intervals i whose both ends lie in [z0, z1]."""
        return np.flatnonzero((self.z[:-1] >= z0) & (self.z[1:] <= z1))

    # --- interior envelope queries
    def _range(self, z0, z1):
        i0 = max(0, int(np.searchsorted(self.z, z0, side="right")) - 1)
        i1 = min(self.nz - 1, int(np.searchsorted(self.z, z1, side="left")))
        return slice(i0, i1 + 1)

    def floor(self, z0, z1) -> float:
        return float(self.y_bot[self._range(z0, z1)].max())

    def half_width(self, z0, z1, y) -> float:
        """Smallest hull half-width at height ``y`` over stations covering [z0, z1] (0 above the roof)."""
        sl = self._range(z0, z1)
        k0 = self.segs[0]  # from the corner start upwards: y non-decreasing, x non-increasing
        best = np.inf
        for hx, hy in zip(self.half2d[sl, k0:, 0], self.half2d[sl, k0:, 1]):
            if y >= hy[-1] or y <= hy[0]:
                return 0.0
            best = min(best, float(np.interp(y, hy, hx)))
        return best

    def contains(self, pts: np.ndarray, margin: float) -> np.ndarray:
        """(n,) bool: points strictly inside the hull with clearance ``margin`` (metres): inside the
        cross-section polygons of both bracketing stations, at least ``margin`` from their edges."""
        pts = np.asarray(pts, np.float64)
        z = pts[:, 2]
        ok = (z > self.z[0] + margin) & (z < self.z[-1] - margin)
        i = np.clip(np.searchsorted(self.z, z) - 1, 0, self.nz - 2)
        # inside both bracketing station polygons (the hull between them is their linear blend)
        n = len(pts)
        q = np.concatenate([pts[:, :2], pts[:, :2]])
        r = _in_polygon(q, self.loop2d[np.concatenate([i, i + 1])], margin)
        return ok & r[:n] & r[n:]


def _in_polygon(p: np.ndarray, poly: np.ndarray, margin: float) -> np.ndarray:
    """p (n, 2), poly (n, m, 2) per-point polygons -> inside (even-odd) and >= margin from every edge."""
    a = poly
    b = np.roll(poly, -1, axis=1)
    px, py = p[:, None, 0], p[:, None, 1]
    cond = (a[..., 1] > py) != (b[..., 1] > py)
    with np.errstate(divide="ignore", invalid="ignore"):
        xint = a[..., 0] + (py - a[..., 1]) * (b[..., 0] - a[..., 0]) / (b[..., 1] - a[..., 1])
    inside = (np.sum(cond & (px < xint), axis=1) % 2) == 1
    ab = b - a
    ap = p[:, None, :] - a
    L2 = np.maximum((ab ** 2).sum(-1), 1e-18)
    tt = np.clip((ap * ab).sum(-1) / L2, 0, 1)
    d2 = ((ap - ab * tt[..., None]) ** 2).sum(-1)
    return inside & (d2.min(axis=1) > margin ** 2)


def _budget(target: int, has_interior: bool, open_windows: bool = False):
    """Split a face budget: (hull stations, loop vertices, wheel major segs, wheel minor segs, box subdiv,
    steering major segs)."""
    wheel = 0.16 * target
    n_maj = int(np.clip(round(np.sqrt(wheel / 4 / (2 / 3 + 4 / 8))), 16, 128))
    n_min = max(8, n_maj // 3)
    interior = 0.22 * target if has_interior else 0.0
    box_s = int(np.clip(round(np.sqrt(max(interior * 0.8, 1) / (12 * 11))), 1, 16))
    st_maj = int(np.clip(round(np.sqrt(max(interior, 1) * 0.1)), 16, 96))
    wheel_faces = 4 * (2 * n_maj * n_min + 4 * n_maj)
    hull = max(1500.0, target - wheel_faces - interior)
    hull /= 0.87 * (0.87 if open_windows else 1.0)  # stations lost around the arches / window holes
    nz = int(round(np.sqrt(hull / (2 * 0.55))))
    nc = int(max(28, 2 * round(0.55 * nz / 2)))
    return nz, nc, n_maj, n_min, box_s, st_maj


def make_car(rng: np.random.Generator, target_faces: int | None = None, **overrides) -> SynthModel:
    """Generate one car (finalised: ShapeNet v2 frame, unit bbox diagonal).

    Args:
        rng: numpy Generator; the result is a deterministic function of its state.
        target_faces: approximate face count (default: log-uniform in [5.5k, 18k]); 50_000 gives
            benchmark-sized cars. Defects (duplicates, dropped faces, open windows) move it by a few %.
        **overrides: any of ``body_style`` (sedan/hatchback/pickup/van), ``has_interior`` (bool),
            ``seat_rows`` (1-3, requested; fewer if they do not fit), ``windows`` ("glazed"/"open"),
            ``soup`` (bool), ``length``/``width``/``height``/``wheel_radius`` (metres), ``n_drop`` (hull
            faces to delete), ``dup_fraction``, ``flip_fraction``, ``flip_part`` (bool), ``defects`` (False
            disables all defects).

    Returns:
        SynthModel with labels family, variant, body_style, has_interior, seat_rows, windows, ...

    The steps below run in the order in which they draw from ``rng``; that order is part of the output
    (same seed -> same car), so keep it when editing.
    """
    o = dict(overrides)
    style, has_interior, windows, soup, target_faces = _choose_options(rng, o, target_faces)
    prof = _PROFILES[style]
    dims = _choose_dimensions(rng, o, style)
    pts, belt = _side_profile(rng, style, dims.L, dims.H)
    nz, nc, n_maj, n_min, box_s, st_maj = _budget(int(target_faces), has_interior, windows == "open")
    dims.R = _wheel_radius_under_arches(pts, dims)
    hull = _build_hull(rng, dims, prof, pts, belt, nz, max(nc, 28))
    win = {**_end_window_faces(hull, prof, pts), **_side_window_faces(rng, hull, prof)}
    materials = _materials(rng)
    pb = PartBuilder()
    points = _add_body_and_glass(pb, hull, win, glazed=windows == "glazed")
    _add_wheels(pb, rng, dims, n_maj, n_min)
    seat_rows = 0
    if has_interior:
        seat_rows = _add_cabin(pb, rng, materials, hull, style, pts[prof["ws0"], 0], belt,
                               o.pop("seat_rows", 0), box_s, st_maj)
        has_interior = seat_rows > 0
    o.pop("seat_rows", None)
    labels = dict(family="car", variant="soup" if soup else style, body_style=style,
                  has_interior=int(has_interior), seat_rows=int(seat_rows), windows=windows, length_m=dims.L)
    model = pb.build(materials, labels, {"points": points})
    model.is_interior_part = [n.startswith(INTERIOR_PREFIXES) for n in model.part_names]
    n_drop, dup, flip, flip_part = _choose_defects(rng, o)
    if o:
        raise TypeError(f"unknown overrides: {sorted(o)}")
    apply_defects(model, rng, drop_parts=("body",), n_drop=n_drop, dup_fraction=dup, flip_fraction=flip,
                  flip_part=flip_part, soup=soup)
    return finalize(model)


# ------------------------------------------------------------------------------------ make_car's steps
@dataclass
class _Dims:
    """Overall sizes of one car (metres, build frame): length ``L`` (along z), height ``H`` (y), width
    ``W`` (x), wheel radius ``R``, ground clearance ``clear`` and the two axle positions (z from the rear
    bumper)."""

    L: float
    H: float
    W: float
    R: float
    clear: float
    z_front_axle: float
    z_rear_axle: float

    @property
    def axles(self) -> tuple[float, float]:
        """(front, rear) axle z (metres)."""
        return (self.z_front_axle, self.z_rear_axle)

    @property
    def Ra(self) -> float:
        """Wheel-arch radius (metres): 1.12 x the wheel radius."""
        return 1.12 * self.R


def _choose_options(rng, o: dict, target_faces):
    """Pop (or draw) the discrete choices from the overrides ``o``: returns (body style, has_interior,
    windows "glazed"/"open", soup, target face count)."""
    style = o.pop("body_style", None) or str(rng.choice(BODY_STYLES, p=STYLE_P))
    if style not in _PROFILES:
        raise ValueError(f"unknown body_style {style!r}; expected one of {BODY_STYLES}")
    has_interior = bool(o.pop("has_interior")) if "has_interior" in o else bool(rng.random() < 0.5)
    windows = o.pop("windows", None) or ("glazed" if rng.random() < 0.7 else "open")
    if windows not in ("glazed", "open"):
        raise ValueError("windows must be 'glazed' or 'open'")
    soup = bool(o.pop("soup")) if "soup" in o else bool(rng.random() < 0.1)
    if target_faces is None:
        target_faces = int(np.exp(rng.uniform(np.log(5500), np.log(18000))))
    return style, has_interior, windows, soup, target_faces


def _choose_dimensions(rng, o: dict, style: str) -> _Dims:
    """Draw length / height / width / wheel radius (each overridable from ``o``; drawn even when
    overridden), clearance, wheelbase and front overhang for ``style``: a :class:`_Dims` in metres."""
    dL, dH, dW, dR, dC, dWB = _DIMS[style]
    L = float(o.pop("length", _u(rng, dL)))
    H = float(o.pop("height", _u(rng, dH)))
    W = float(o.pop("width", _u(rng, dW)))
    R = float(o.pop("wheel_radius", _u(rng, dR)))
    clear = _u(rng, dC)
    wb = _u(rng, dWB) * L
    front_oh = (L - wb) * rng.uniform(0.47, 0.55)
    z_front_axle = L - front_oh
    return _Dims(L, H, W, R, clear, z_front_axle, z_front_axle - wb)


def _side_profile(rng, style: str, L: float, H: float):
    """Jittered side-profile polygon of ``style``: returns (pts (k, 2) as (z, y) metres with z
    non-decreasing, belt-line height y in metres). Pickups get a crew cab half the time."""
    prof = _PROFILES[style]
    pts = np.array(prof["pts"], dtype=np.float64)
    if style == "pickup" and rng.random() < 0.5:  # crew cab: longer cabin, shorter bed
        pts[3:6, 0] -= 0.12
    pts[1:-1, 0] += rng.uniform(-0.008, 0.008, len(pts) - 2)
    pts[1:-1, 1] += rng.uniform(-0.02, 0.02, len(pts) - 2)
    pts[:, 0] = np.maximum.accumulate(pts[:, 0])
    pts[[pi for pi in range(len(pts)) if pts[pi, 1] > 0.99], 1] = 1.0
    pts *= [L, H]
    belt = (prof["belt"] + rng.uniform(-0.015, 0.015)) * H
    return pts, belt


def _wheel_radius_under_arches(pts: np.ndarray, dims: _Dims) -> float:
    """Wheel radius (metres), shrunk so that each arch (radius 2.12 R above the ground, plus 16 cm) stays
    below the smoothed bonnet / boot line ``y_top`` around its axle."""
    R = dims.R
    Ra = 1.12 * R
    for za in dims.axles:
        ytop_a = float(smooth_curve(pts, np.array([za - Ra, za, za + Ra]), _SIGMA).min())
        R = min(R, (ytop_a - 0.14 - 0.02) / 2.12)
    return R


def _build_hull(rng, dims: _Dims, prof: dict, pts: np.ndarray, belt: float, nz: int, nc: int) -> _Hull:
    """The lofted hull: about ``nz`` stations along z, ``nc`` vertices per loop; top from the smoothed
    profile ``pts``, floor with wheel arches, plan-view rounded corners, greenhouse taper and roof crown
    (metres, build frame)."""
    zs = _stations(dims, prof, pts, nz)
    half_w = _plan_half_width(rng, zs, dims.L, dims.W)
    y_top = smooth_curve(pts, zs, _SIGMA)
    y_bot = _floor_heights(zs, dims, y_top)
    y_sh = np.minimum(belt, y_top)
    taper = _u(rng, (0.10, 0.2))
    crown = _u(rng, (0.02, 0.05))
    return _Hull(zs, y_bot, y_top, y_sh, half_w, taper, crown, _loop_segments(nc))


def _stations(dims: _Dims, prof: dict, pts: np.ndarray, nz: int) -> np.ndarray:
    """Sorted station z's (metres): ``nz`` spaced uniformly with denser ends, the ones near each axle
    replaced by an arch polygon (z of a half circle of radius ``dims.Ra``), and midpoints added along a
    short steep rear window."""
    L, Ra = dims.L, dims.Ra
    t = np.linspace(0, 1, nz)
    zs = L * (0.8 * t + 0.2 * (1 - np.cos(np.pi * t)) / 2)
    n_arch = max(8, int(round(nz * 0.09)))
    arch_z = []
    for za in dims.axles:
        phi = np.linspace(0, np.pi, n_arch + 1)
        arch_z.append(za + Ra * np.cos(phi))
        zs = zs[np.abs(zs - za) > Ra + 0.35 * L / nz]
    zs = np.unique(np.concatenate([zs] + arch_z))
    if prof["rw0"] is not None and pts[prof["rw1"], 0] - pts[prof["rw0"], 0] < 0.1 * L:
        # short, steep rear glass (hatchback): densify its stations so the window gets enough cells
        lo, hi = pts[prof["rw0"], 0], pts[prof["rw1"], 0]
        m = (zs[:-1] >= lo - 0.1) & (zs[1:] <= hi + 0.1)
        zs = np.unique(np.concatenate([zs, 0.5 * (zs[:-1] + zs[1:])[m]]))
    return zs


def _plan_half_width(rng, zs: np.ndarray, L: float, W: float) -> np.ndarray:
    """(len(zs),) hull half-width (metres) at each station: W / 2, rounded near both bumpers by circles of
    random radii (front 0.25-0.45 m, rear 0.2-0.4 m)."""
    rp_f, rp_r = _u(rng, (0.25, 0.45)), _u(rng, (0.2, 0.4))
    half = 0.5 * W
    d_f, d_r = L - zs, zs
    half_w = np.full_like(zs, half)
    for d, rp in ((d_f, rp_f), (d_r, rp_r)):
        m = d < rp
        half_w[m] = np.minimum(half_w[m], half - rp + np.sqrt(np.maximum(rp ** 2 - (rp - d[m]) ** 2, 0)))
    return np.maximum(half_w, half - max(rp_f, rp_r))


def _floor_heights(zs: np.ndarray, dims: _Dims, y_top: np.ndarray) -> np.ndarray:
    """(len(zs),) floor height y (metres): ground clearance, bumpers tucked up over the last 0.3 m, raised
    into a circular arch over each axle, and at least 0.14 m below ``y_top``."""
    d_f, d_r = dims.L - zs, zs
    y_bot = dims.clear + 0.09 * np.clip(1 - np.minimum(d_f, d_r) / 0.3, 0, 1) ** 2
    for za in dims.axles:
        dz = zs - za
        m = np.abs(dz) <= dims.Ra + 1e-9
        y_bot[m] = np.maximum(y_bot[m], dims.R + np.sqrt(np.maximum(dims.Ra ** 2 - dz[m] ** 2, 0)))
    return np.minimum(y_bot, y_top - 0.14)


def _loop_segments(nc: int) -> tuple[int, int, int, int, int]:
    """Split the ``nc // 2`` segments of a half loop into (bottom, lower corner, flank, greenhouse band,
    roof) counts for :class:`_Hull`."""
    S = nc // 2
    nb, ncn, ns = max(2, round(0.14 * S)), max(2, round(0.10 * S)), max(2, round(0.18 * S))
    ng = max(5, round(0.26 * S))
    nr = max(3, S - nb - ncn - ns - ng)
    return nb, ncn, ns, ng, nr


def _end_window_faces(hull: _Hull, prof: dict, pts: np.ndarray) -> dict[str, np.ndarray]:
    """Hull face ids of the windscreen and (if the style has one) the rear window: the roof cells
    between the profile's glazing points, ``_WINDOW_EDGE`` metres in from each end. Draws nothing."""
    win = {}
    k_top = np.arange(hull.k_roof + 1, hull.n_half - 1)
    ws1, ws0 = pts[prof["ws1"], 0], pts[prof["ws0"], 0]
    cells = hull.station_cells(ws1 + _WINDOW_EDGE, ws0 - _WINDOW_EDGE)
    if len(cells) >= 2:
        win["windscreen"] = hull.cell_faces(cells, k_top)
    if prof["rw0"] is not None:
        rw0, rw1 = pts[prof["rw0"], 0], pts[prof["rw1"], 0]
        cells = hull.station_cells(rw0 + _WINDOW_EDGE, rw1 - _WINDOW_EDGE)
        if len(cells) >= 2:
            win["rear"] = hull.cell_faces(cells, k_top)
    return win


def _side_window_faces(rng, hull: _Hull, prof: dict) -> dict[str, np.ndarray]:
    """Hull face ids of the side windows ``side_{right,left}_<j>``: the greenhouse band where it is tall,
    split into 1-3 windows per side by pillars 7-12 cm wide."""
    g, zs = hull.g, hull.z
    gmax = float(g.max())
    k_side = np.arange(hull.k_band + 1, hull.k_roof - 1)
    tall = np.flatnonzero(g >= 0.55 * gmax)
    z_lo, z_hi = zs[tall[0]] + 0.04, zs[tall[-1]] - 0.04
    n_side = int(rng.choice(prof["side_windows"]))
    pw = _u(rng, (0.07, 0.12))
    bounds = np.linspace(z_lo, z_hi, n_side + 1)
    win = {}
    for j in range(n_side):
        a = bounds[j] + (pw / 2 if j > 0 else 0)
        b = bounds[j + 1] - (pw / 2 if j < n_side - 1 else 0)
        cells = hull.station_cells(a, b)
        cells = cells[(g[cells] >= 0.5 * gmax) & (g[cells + 1] >= 0.5 * gmax)]
        if len(cells) >= 1:
            for side, name in ((True, "right"), (False, "left")):
                kk = k_side if side else (hull.nc - 1 - k_side)
                win[f"side_{name}_{j + 1}"] = hull.cell_faces(cells, kk, both_sides=False)
    return win


def _materials(rng) -> dict[str, dict]:
    """The exterior materials (``Kd`` RGB in [0, 1], opacity ``d``), with a random paint colour."""
    paint = _PAINTS[int(rng.integers(len(_PAINTS)))]
    return {
        "paint": {"Kd": paint, "d": 1.0},
        "glass": {"Kd": (0.3, 0.35, 0.4), "d": 0.3},
        "tyre": {"Kd": (0.05, 0.05, 0.05), "d": 1.0},
        "rim": {"Kd": (0.7, 0.7, 0.72), "d": 1.0},
    }


def _add_body_and_glass(pb: PartBuilder, hull: _Hull, win: dict[str, np.ndarray], glazed: bool) -> dict:
    """Add the ``body`` part (hull minus the window cells ``win``) and, when ``glazed``, one ``glass_*``
    part per window with its own vertices. Returns the meta points (build frame, metres, each (1, 3)):
    ``window_<name>`` (window centre) and ``window_origin_<name>`` (inside the cabin, on a ray through
    it). Draws nothing."""
    hv, hf = hull.mesh
    all_win = np.concatenate(list(win.values())) if win else np.zeros(0, np.int64)
    body_mask = np.ones(len(hf), dtype=bool)
    body_mask[all_win] = False
    pb.add("body", (hv, hf[body_mask]), "paint")
    gmax = float(hull.g.max())
    points = {}
    for name, ids in win.items():
        fw = hf[ids]
        used, inv = np.unique(fw, return_inverse=True)
        if glazed:
            pb.add(f"glass_{name}", (hv[used], inv.reshape(-1, 3)), "glass")
        cen = hv[used].mean(axis=0)
        if not name.startswith("side"):
            cen[0] += 0.031  # off the centre line, where the mesh has an edge
        points[f"window_{name}"] = cen[None]
        # a point inside the cabin on the ray through the window centre
        if name.startswith("side"):
            origin = np.array([0.0, cen[1], cen[2]])
        else:
            origin = np.array([cen[0], cen[1] - 0.25 * gmax, cen[2] + (-0.3 if name == "windscreen" else 0.3)])
        points[f"window_origin_{name}"] = origin[None]
    return points


def _add_wheels(pb: PartBuilder, rng, dims: _Dims, n_maj: int, n_min: int) -> None:
    """Add four wheels ``wheel_<f|r><l|r>_{tyre,rim}`` under the arches, outside the hull: a torus tyre
    (radius ``dims.R``, 18-26 cm wide, ``n_maj`` x ``n_min`` segments) and a cylinder rim."""
    tw = _u(rng, (0.18, 0.26))
    R = dims.R
    r_rad = _u(rng, (0.3, 0.42)) * R
    x_w = 0.5 * dims.W - tw / 2 - 0.03
    for za, fr in ((dims.z_front_axle, "f"), (dims.z_rear_axle, "r")):
        for sx, lr in ((1, "l"), (-1, "r")):
            c = np.array([sx * x_w, R, za])
            pb.add(f"wheel_{fr}{lr}_tyre", torus(c, (1, 0, 0), R - r_rad, r_rad, n_maj, n_min, tw / 2), "tyre")
            pb.add(f"wheel_{fr}{lr}_rim", cylinder(c, (1, 0, 0), R - r_rad, 0.8 * tw, n_maj), "rim")


def _add_cabin(pb: PartBuilder, rng, materials: dict, hull: _Hull, style: str, z_ws0: float, belt: float,
               seat_rows, box_s: int, st_maj: int) -> int:
    """Add the interior materials to ``materials`` and the interior parts to ``pb`` (``seat_rows`` rows
    requested, drawn per style when 0/None); returns the rows placed. With none placed, every interior
    part is removed again."""
    materials.update({
        "seat": {"Kd": tuple(float(x) for x in rng.uniform(0.05, 0.5, 3)), "d": 1.0},
        "dash": {"Kd": (0.12, 0.12, 0.13), "d": 1.0},
        "plastic": {"Kd": (0.05, 0.05, 0.05), "d": 1.0},
    })
    want_rows = int(seat_rows or 0) or int(rng.choice([1, 2, 3], p=_ROW_P[style]))
    rows = _add_interior(pb, hull, rng, z_ws0, belt, want_rows, box_s, st_maj)
    if rows == 0:  # could not fit anything: remove leftovers
        for n in pb.names():
            if n.startswith(INTERIOR_PREFIXES):
                pb.remove(n)
    return rows


def _choose_defects(rng, o: dict):
    """Pop (or draw) the defect settings from the overrides ``o``: (faces to drop, duplicate fraction,
    flip fraction, flip one whole part). Each default is drawn even when overridden; ``defects=False``
    gives no defects and draws nothing."""
    if o.pop("defects", True):
        n_drop = int(o.pop("n_drop", rng.integers(2, 25) if rng.random() < 0.3 else 0))
        dup = float(o.pop("dup_fraction", rng.uniform(0.002, 0.02) if rng.random() < 0.35 else 0.0))
        flip = float(o.pop("flip_fraction", rng.uniform(0.002, 0.02) if rng.random() < 0.35 else 0.0))
        flip_part = bool(o.pop("flip_part", rng.random() < 0.15))
    else:
        n_drop, dup, flip, flip_part = 0, 0.0, 0.0, False
    for k in ("n_drop", "dup_fraction", "flip_fraction", "flip_part"):
        o.pop(k, None)
    return n_drop, dup, flip, flip_part


# ----------------------------------------------------------------------------------------- interior
def _fit(pb: PartBuilder, hull: _Hull, name: str, mesh, material: str, tries: int = 8) -> bool:
    """Add an interior part, shrinking it about its bbox centre until every vertex clears the hull."""
    v, f = mesh
    c = 0.5 * (v.min(0) + v.max(0))
    for _ in range(tries):
        if hull.contains(v, 1.5 * INTERIOR_MARGIN).all():
            pb.add(name, (v, f), material, interior=True)
            return True
        v = c + (v - c) * 0.9
    return False


def _add_interior(pb, hull: _Hull, rng, z_ws0, belt, want_rows, s, st_maj) -> int:
    """Dashboard, up to ``want_rows`` seat rows and (with a driver's seat) the steering wheel; ``s`` is
    the box subdivision, ``st_maj`` the steering rim's segments. Returns the rows actually placed."""
    zb, ytb = _add_dashboard(pb, hull, rng, z_ws0, belt)
    rows, x_driver = _add_seat_rows(pb, hull, rng, zb, want_rows, s)
    if rows and x_driver is not None:
        _add_steering_wheel(pb, hull, rng, x_driver, zb, ytb, belt, st_maj)
    return rows


def _add_dashboard(pb, hull: _Hull, rng, z_ws0: float, belt: float):
    """Add ``dashboard`` if it fits: a trapezoid (z, y) profile 30-42 cm deep just behind the windscreen
    base ``z_ws0``, extruded across the car. Returns (zb, ytb): its rear z and rear top y (metres), which
    place the seats and the steering wheel even when the dashboard itself did not fit."""
    dd = _u(rng, (0.3, 0.42))
    zf, zb = z_ws0 - 0.06, z_ws0 - 0.06 - dd
    y_low = belt - _u(rng, (0.25, 0.35))
    ytf = min(float(np.interp(zf, hull.z, hull.y_top)), belt + 0.02) - 0.06
    ytb = min(float(np.interp(zb, hull.z, hull.y_top)) - 0.08, belt + _u(rng, (0.0, 0.06)))
    y_low = max(y_low, hull.floor(zb, zf) + _INTERIOR_GAP)
    hw = min(hull.half_width(zb, zf, y_low), hull.half_width(zf - 0.01, zf, ytf),
             hull.half_width(zb, zb + 0.01, ytb)) - _INTERIOR_GAP
    if hw > 0.3 and ytf > y_low + 0.05:
        poly = np.array([[zb, y_low], [zf, y_low], [zf, ytf], [zb, ytb]])
        _fit(pb, hull, "dashboard", extrude_polygon(poly, -hw, hw), "dash")
    return zb, ytb


@dataclass
class _SeatRow:
    """Geometry shared by the seats of one row (metres, build frame): cushion from z0 (rear) to z1
    (front), y0 (bottom) to y1 (top), depth ``cd``, thickness ``ct``; backrest thickness ``bt`` and height
    ``bh`` (shortened in place while seats are fitted, so later seats of the row start from it), tilted
    backwards by ``rot`` (3, 3), whose image of +y is ``up`` (3,)."""

    z0: float
    z1: float
    y0: float
    y1: float
    cd: float
    ct: float
    bt: float
    bh: float
    rot: np.ndarray
    up: np.ndarray


def _add_seat_rows(pb, hull: _Hull, rng, zb: float, want_rows: int, s: int):
    """Add up to ``want_rows`` seat rows behind the dashboard's rear ``zb``, front to back, stopping at
    the first row that does not fit (past the cabin rear, narrower than 0.4 m, or no seat placed).
    Returns (rows placed, driver's seat centre x or None)."""
    rows = 0
    z_front = zb - _u(rng, (0.35, 0.48))  # front edge of the first cushion
    pitch = _u(rng, (0.78, 0.9))
    gh = np.flatnonzero(hull.g >= 0.3 * hull.g.max())
    z_cabin_rear = float(hull.z[gh[0]]) if len(gh) else hull.z[0]
    kind_front = "bucket" if rng.random() < 0.6 else "plain"
    x_driver = None
    for r in range(want_rows):
        cd, ct = _u(rng, (0.45, 0.55)), _u(rng, (0.08, 0.14))
        z1 = z_front - r * pitch
        z0 = z1 - cd
        bt = _u(rng, (0.08, 0.13))
        if z0 - bt < z_cabin_rear - 0.1:
            break
        y0 = hull.floor(z0 - 0.2, z1) + _u(rng, (0.16, 0.26))
        y1 = y0 + ct
        wi = min(hull.half_width(z0 - 0.2, z1, y0), hull.half_width(z0 - 0.2, z1, y1 + 0.1)) - _INTERIOR_GAP
        if wi < 0.4:
            break
        kind = kind_front if r == 0 else ("bench" if rng.random() < 0.6 else kind_front)
        seats, x_drv = _row_seats(rng, kind, wi, pick_driver=r == 0)
        if r == 0:
            x_driver = x_drv
        bh = _u(rng, (0.5, 0.68))
        tilt = np.deg2rad(_u(rng, (8, 22)))
        rot = rotation_matrix((1, 0, 0), -tilt)
        row = _SeatRow(z0, z1, y0, y1, cd, ct, bt, bh, rot, rot @ np.array([0.0, 1.0, 0.0]))
        placed = 0
        for pos, xc, sw in seats:
            placed += _add_seat(pb, hull, f"seat_r{r + 1}_{pos}", kind, xc, sw, row, s)
        if placed == 0:
            break
        rows += 1
    return rows, x_driver


def _row_seats(rng, kind: str, wi: float, pick_driver: bool):
    """Seats of one row whose usable half-width is ``wi`` (metres): [(position, centre x, width)], one
    ``bench`` or a ``left`` / ``right`` pair; and, with ``pick_driver`` and a pair, the driver's centre x
    (else None)."""
    if kind == "bench":
        return [("bench", 0.0, 2 * (wi - _u(rng, (0.02, 0.06))))], None
    sw = min(_u(rng, (0.45, 0.55)), wi - 0.1)
    xs = wi - sw / 2 - _u(rng, (0.02, 0.06))
    if xs - sw / 2 < 0.04:
        sw = xs * 2 - 0.08 if xs > 0.3 else sw
    x_driver = (xs if rng.random() < 0.5 else -xs) if pick_driver else None
    return [("left", xs, sw), ("right", -xs, sw)], x_driver


def _add_seat(pb, hull: _Hull, pre: str, kind: str, xc: float, sw: float, row: _SeatRow, s: int) -> bool:
    """Add one seat ``<pre>_{cushion,back}`` (plus ``_headrest`` and ``_bolster_{l,r}`` for a bucket seat)
    centred at x = ``xc``, ``sw`` metres wide; the backrest is shortened (``row.bh``) until it clears the
    roof / rear glass. Returns False (adding nothing) when the cushion does not fit. Draws nothing."""
    cushion = box([xc, 0.5 * (row.y0 + row.y1), 0.5 * (row.z0 + row.z1)], [sw, row.ct, row.cd], s)
    if not _fit(pb, hull, f"{pre}_cushion", cushion, "seat"):
        return False
    pivot = np.array([xc, row.y1 - 0.02, row.z0 + row.bt / 2])
    for _ in range(6):  # shorten the backrest until it clears the roof / rear glass
        back = box(pivot + row.up * row.bh / 2, [sw, row.bh, row.bt], s, row.rot)
        if hull.contains(back[0], 1.5 * INTERIOR_MARGIN).all():
            break
        row.bh *= 0.85
    _fit(pb, hull, f"{pre}_back", back, "seat")
    if kind == "bucket":
        hr = box(pivot + row.up * (row.bh + 0.04 + 0.09), [0.55 * sw, 0.18, 0.9 * row.bt], max(1, s // 2),
                 row.rot)
        _fit(pb, hull, f"{pre}_headrest", hr, "seat", tries=1)
        for side in (-1, 1):
            bx = xc + side * (sw / 2 - 0.04)
            _fit(pb, hull, f"{pre}_bolster_{'l' if side > 0 else 'r'}",
                 box([bx, row.y1 + 0.02, 0.5 * (row.z0 + row.z1)], [0.08, 0.06, row.cd * 0.9], max(1, s // 2)),
                 "seat", 2)
    return True


def _add_steering_wheel(pb, hull: _Hull, rng, x_driver: float, zb: float, ytb: float, belt: float,
                        st_maj: int) -> None:
    """Add ``steering_wheel`` (torus rim 16-19 cm radius, ``st_maj`` segments, tilted 18-32 deg towards
    the driver at x = ``x_driver``, 10-16 cm behind the dashboard rear ``zb``, shrunk to fit) and, if the
    rim fits, ``steering_column`` and three ``steering_spoke_<j>``."""
    alpha = np.deg2rad(_u(rng, (18, 32)))
    normal = np.array([0.0, np.sin(alpha), -np.cos(alpha)])  # faces the driver (rearwards, up)
    rw = _u(rng, (0.16, 0.19))
    tr = _u(rng, (0.014, 0.022))
    wc = np.array([x_driver, min(ytb, belt) + _u(rng, (0.0, 0.04)), zb - _u(rng, (0.1, 0.16))])
    for scale in (1.0, 0.9, 0.8, 0.7):
        ring = torus(wc, normal, rw * scale, tr, st_maj, max(8, st_maj // 4))
        if hull.contains(ring[0], 1.5 * INTERIOR_MARGIN).all():
            break
    if _fit(pb, hull, "steering_wheel", ring, "plastic", tries=1):
        cl = _u(rng, (0.2, 0.32))
        _fit(pb, hull, "steering_column",
             cylinder(wc - normal * cl / 2, normal, _u(rng, (0.022, 0.032)), cl, 16), "plastic", tries=1)
        for j, ang in enumerate(np.deg2rad([90.0, 210.0, 330.0])):
            d = rotation_matrix(normal, ang) @ np.cross(normal, [1.0, 0.0, 0.0])
            d /= np.linalg.norm(d)
            rot_sp = np.stack([np.cross(d, normal), d, normal], axis=1)
            sp = box(wc + d * rw * scale / 2, [0.03, rw * scale, 0.012], 1, rot_sp)
            _fit(pb, hull, f"steering_spoke_{j + 1}", sp, "plastic", tries=1)
