"""Seeded random tube generator (paper section II): centreline, exact walls, local width.

A tube is a straight "entrance canal" (where the snake is introduced in a controlled way,
constant width, smooth walls) followed by ``length`` metres of random tube: bends of random
heading change, smooth width variation and wall roughness (bumps of a controlled amplitude and
wavelength, independent on each wall). Arc length ``s`` runs along the centreline from the
canal's start (``s = 0``) to the tube end (``s = canal + length``).

Two wall styles (``TubeConfig.wall_style``): "smooth" walls carry bumps of a controlled amplitude
and wavelength; "blocky" walls are piecewise straight, as the paper's walls of rectangular
meshes: each wall is a chain of straight pieces about ``block_length`` long with corners
between them (its own corners, independent of the other wall's), each corner displaced by up to
``roughness_amplitude``; in bends the pieces are chords, so long blocks make a coarse polygon.
Both styles are one signed-distance field for the simulator (sim/sdf.py), never separate
pieces of geometry.

Each wall is an offset of the centreline along its normal: ``left = c + n * o_left(s)``,
``right = c - n * o_right(s)``. The paper's width (from a wall point P to the closest point Q
on the opposing wall) is at most ``o_left + o_right``, and slightly less where the walls are
sloped; the generator keeps ``o_left + o_right`` inside the requested range with a margin that
covers that slope, and :func:`paper_width` measures the real thing on the polylines.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.spatial import cKDTree

__all__ = [
    "WALL_STYLES",
    "Tube",
    "TubeConfig",
    "arc_tube",
    "distance_to_polyline",
    "generate_tube",
    "paper_width",
]

_DS = 0.02  # centreline sample spacing (m); walls are linear between samples (error < 0.1 mm)
WALL_STYLES = ("smooth", "blocky")


@dataclass(frozen=True)
class TubeConfig:
    """Everything that defines one tube; ``seed`` makes it reproducible."""

    seed: int = 0
    length: float = 20.0  # random part of the tube, after the entrance canal (m)
    entrance_canal_length: float = 7.0  # straight canal holding the laid-out snake (m)
    turn_max_deg: float = 60.0  # amount of turning: largest heading change of one bend
    bend_length: float = 3.0  # sharpness: a bend's turn is spread over this length (m)
    min_radius: float = 1.5  # hard limit on sharpness: no centreline radius below this (m)
    straight_max: float = 1.5  # longest straight between two bends (m)
    width_min: float = 0.40  # paper's width lower bound (m), known a priori to the robot
    width_max: float = 0.45  # paper's width upper bound (m)
    width_wavelength: float = 3.0  # slow width variation between the bounds (m)
    roughness_amplitude: float = 0.005  # wall bumps, each wall independently (m); 0 = smooth
    roughness_wavelength: float = 0.6  # typical bump wavelength (m); smooth walls only
    wall_style: str = "smooth"  # "smooth": bumps; "blocky": straight pieces with corners
    block_length: float = 0.25  # blocky walls: typical length of one straight piece (m)
    wall_friction: float = 0.9  # wall/snake static friction coefficient (authors' default)
    floor_friction: float = 0.001  # floor/snake friction, applied explicitly as a force

    def __post_init__(self) -> None:
        positive = ("length", "entrance_canal_length", "bend_length", "min_radius")
        for name in positive:
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) > 0):
                raise ValueError(f"tube {name} must be positive, got {getattr(self, name)!r}")
        if not 0 < self.width_min <= self.width_max:
            raise ValueError(
                f"need 0 < width_min <= width_max, got {self.width_min}, {self.width_max}"
            )
        if self.roughness_amplitude < 0 or self.roughness_wavelength <= 0:
            raise ValueError("roughness amplitude must be >= 0 and wavelength > 0")
        if self.wall_style not in WALL_STYLES:
            raise ValueError(f"wall_style must be one of {WALL_STYLES}, got {self.wall_style!r}")
        if not (math.isfinite(self.block_length) and self.block_length > 0):
            raise ValueError(f"block_length must be positive, got {self.block_length!r}")
        if self.wall_friction < 0 or self.floor_friction < 0:
            raise ValueError("friction coefficients must be >= 0")
        if self.min_radius <= 0.5 * self.width_max + 0.15:
            raise ValueError("min_radius must exceed half the tube width plus 0.15 m")
        if _width_margin(self) < -1e-12:
            if self.wall_style == "blocky":
                raise ValueError(
                    f"blocky walls (pieces of ~{self.block_length} m, roughness amplitude "
                    f"{self.roughness_amplitude} m, bends down to R {self.min_radius} m) do not "
                    f"fit in the width range [{self.width_min}, {self.width_max}] m: use shorter "
                    "blocks, less roughness or a larger min_radius"
                )
            raise ValueError(
                f"roughness amplitude {self.roughness_amplitude} m does not fit in the width "
                f"range [{self.width_min}, {self.width_max}] m"
            )

    def to_dict(self) -> dict:
        return asdict(self)


def _slope_margin(cfg: TubeConfig) -> float:
    """How much the paper's width can fall below o_left + o_right on sloped, bumpy walls."""
    a = cfg.roughness_amplitude
    slope = 2.0 * math.pi * a / (0.7 * cfg.roughness_wavelength)  # steepest bump slope
    # From P, the opposing wall tilted by `slope` is nearer by w (1 - cos slope) ~ w slope^2 / 2.
    return 0.75 * cfg.width_max * slope**2 + (1e-3 if a > 0 else 0.0)


def _block_grid(cfg: TubeConfig) -> tuple[int, float]:
    """Blocky walls: number of straight pieces per wall and their nominal length (m)."""
    n = max(1, int(round(cfg.length / cfg.block_length)))
    return n, cfg.length / n


def _blocky_margin(cfg: TubeConfig) -> float:
    """How much piecewise-straight walls can take from the width range beyond their corners.

    Corners sit at ``h k + U(-h/8, h/8)``, so pieces are between ``3h/4`` and ``5h/4`` long.
    In a bend a piece is a chord of the offset curve: it bulges towards the bend's centre by at
    most the sagitta ``b^2 / 8 R`` (the inner wall's radius is the smallest, ``R_min - w/2``),
    which narrows the tube on the outer wall and widens it on the inner one. A piece tilts by up
    to ``2 a / b_min`` against the centreline; the opposing wall then is nearer to P than the
    offsets say by ~``w tilt^2 / 2`` (as for bumps).
    """
    _, h = _block_grid(cfg)
    b_max, b_min = 1.25 * h, 0.75 * h
    sagitta = 0.0
    if cfg.turn_max_deg > 0:
        sagitta = b_max**2 / (8.0 * (cfg.min_radius - 0.5 * cfg.width_max))
    tilt = 2.0 * cfg.roughness_amplitude / b_min
    slack = 1e-3 if sagitta > 0 or tilt > 0 else 0.0
    return sagitta + 0.75 * cfg.width_max * tilt**2 + slack


def _width_margin(cfg: TubeConfig) -> float:
    """Room left for slow width variation once roughness and slope are accounted for."""
    half_range = 0.5 * (cfg.width_max - cfg.width_min)
    if cfg.wall_style == "blocky":
        return half_range - 2.0 * cfg.roughness_amplitude - _blocky_margin(cfg)
    return half_range - 2.0 * cfg.roughness_amplitude - _slope_margin(cfg)


@dataclass
class Tube:
    """A generated tube: the ground truth the simulator builds and the evaluation reads."""

    config: TubeConfig
    s: np.ndarray  # (K,) arc length along the centreline (m), s[0] = 0 at the canal's start
    centreline: np.ndarray  # (K, 2)
    heading: np.ndarray  # (K,) centreline tangent angle (rad)
    offset_left: np.ndarray  # (K,) distance centreline -> left wall along the normal (m)
    offset_right: np.ndarray  # (K,) distance centreline -> right wall (m)
    left: np.ndarray = field(init=False)  # (K, 2) exact left wall polyline (world)
    right: np.ndarray = field(init=False)  # (K, 2) exact right wall polyline (world)

    def __post_init__(self) -> None:
        normal = np.stack([-np.sin(self.heading), np.cos(self.heading)], axis=-1)
        self.left = self.centreline + normal * self.offset_left[:, None]
        self.right = self.centreline - normal * self.offset_right[:, None]
        self._tree = cKDTree(self.centreline)

    @property
    def width(self) -> np.ndarray:
        """Local width across the centreline normal (``o_left + o_right``), per sample."""
        return self.offset_left + self.offset_right

    @property
    def arc_length(self) -> float:
        """Total centreline length, canal included (m)."""
        return float(self.s[-1])

    @property
    def canal_end(self) -> float:
        """Arc length where the entrance canal ends and the random tube begins (m)."""
        return float(self.config.entrance_canal_length)

    def walls(self) -> list[np.ndarray]:
        """The two wall polylines, ``[left, right]``, (K, 2) each, world frame."""
        return [self.left, self.right]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and signed lateral offset (left positive) of world points.

        The centreline is treated as the smooth curve it samples: heading linear in ``s``
        between samples (a chain of circular arcs, integrated exactly), so the foot point, and
        with it the field's gradient, has no kinks at the samples. (Projecting on the polyline
        instead tilts the normal by up to half a sample's turn, ~0.2 deg at R = 3 m: a hidden
        tangential force of the kind the SDF is there to avoid.) Points before the start or
        past the end project onto the straight extension of the end tangent, so ``s`` may be
        negative or exceed ``arc_length``.
        """
        p = np.atleast_2d(np.asarray(points, dtype=float))
        s_cur = self._polyline_s(p)
        for _ in range(4):  # Newton on f(s) = (p - c(s)) . t(s)
            c, th, kappa = self._curve(s_cur)
            d = p - c
            t = np.stack([np.cos(th), np.sin(th)], axis=-1)
            nrm = np.stack([-np.sin(th), np.cos(th)], axis=-1)
            f = np.einsum("ij,ij->i", d, t)
            lat = np.einsum("ij,ij->i", d, nrm)
            s_cur = s_cur + f / (1.0 - kappa * lat)
        c, th, _ = self._curve(s_cur)
        nrm = np.stack([-np.sin(th), np.cos(th)], axis=-1)
        return s_cur, np.einsum("ij,ij->i", p - c, nrm)

    def _curve(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centre, heading and curvature at arc lengths ``s`` (straight beyond the ends)."""
        k = len(self.s)
        i = np.clip(np.searchsorted(self.s, s, side="right") - 1, 0, k - 2)
        h = self.s[i + 1] - self.s[i]
        kappa = (self.heading[i + 1] - self.heading[i]) / h
        u = s - self.s[i]
        outside = (s < self.s[0]) | (s > self.s[-1])
        before = s < self.s[0]
        kappa = np.where(outside, 0.0, kappa)
        base = np.where(before[:, None], self.centreline[0], self.centreline[i])
        th0 = np.where(before, self.heading[0], self.heading[i])
        after = s > self.s[-1]
        base = np.where(after[:, None], self.centreline[-1], base)
        th0 = np.where(after, self.heading[-1], th0)
        u = np.where(before, s - self.s[0], np.where(after, s - self.s[-1], u))
        mid = th0 + 0.5 * kappa * u
        chord = u * np.sinc(kappa * u / (2.0 * np.pi))  # exact arc: |c(u) - c(0)|
        c = base + chord[:, None] * np.stack([np.cos(mid), np.sin(mid)], axis=-1)
        return c, th0 + kappa * u, kappa

    def _polyline_s(self, p: np.ndarray) -> np.ndarray:
        """Starting guess: arc length of the nearest point on the centreline polyline."""
        _, idx = self._tree.query(p)
        k = len(self.s)
        best_s = np.full(len(p), np.nan)
        best_d = np.full(len(p), np.inf)
        for off in (-1, 0):  # the segments before and after the nearest sample
            i0 = np.clip(idx + off, 0, k - 2)
            a = self.centreline[i0]
            ab = self.centreline[i0 + 1] - a
            seg = np.linalg.norm(ab, axis=-1)
            t = np.einsum("ij,ij->i", p - a, ab) / seg**2
            t = np.clip(t, np.where(i0 == 0, -np.inf, 0.0), np.where(i0 == k - 2, np.inf, 1.0))
            d = np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)
            better = d < best_d
            best_d = np.where(better, d, best_d)
            best_s = np.where(better, self.s[i0] + t * seg, best_s)
        return best_s

    def progress(self, points: np.ndarray) -> np.ndarray:
        """Distance along the tube (arc length of the centreline projection) of world points."""
        return self.project(points)[0]

    def wall_offsets_at(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Left and right wall offsets at arc lengths ``s`` (held constant beyond the ends)."""
        return np.interp(s, self.s, self.offset_left), np.interp(s, self.s, self.offset_right)

    def free_distance(self, points: np.ndarray) -> np.ndarray:
        """Signed clearance to the nearer wall, positive inside the tube (the SDF's field)."""
        s, lat = self.project(points)
        o_left, o_right = self.wall_offsets_at(s)
        return np.minimum(o_left - lat, o_right + lat)

    def to_metadata(self) -> dict:
        """The `tube` metadata record: parameters, seed and the exact wall polylines."""
        return {
            "generator": "sim.tube.generate_tube",
            "seed": self.config.seed,
            "config": self.config.to_dict(),
            "arc_length_m": self.arc_length,
            "canal_end_m": self.canal_end,
            "sample_spacing_m": _DS,
            "walls": {
                "left": np.round(self.left, 6).tolist(),
                "right": np.round(self.right, 6).tolist(),
            },
            "centreline": np.round(self.centreline, 6).tolist(),
        }


def _smooth_process(rng: np.random.Generator, s: np.ndarray, wavelength: float) -> np.ndarray:
    """A smooth random signal in [-1, 1]: three random-phase sines near ``wavelength``."""
    amps = rng.uniform(0.5, 1.0, size=3)
    lams = wavelength * rng.uniform(0.7, 1.4, size=3)
    phases = rng.uniform(0, 2 * np.pi, size=3)
    sig = np.zeros_like(s)
    for a, lam, ph in zip(amps, lams, phases, strict=True):
        sig += a * np.sin(2 * np.pi * s / lam + ph)
    return sig / amps.sum()


def _curvature(cfg: TubeConfig, rng: np.random.Generator, s: np.ndarray) -> np.ndarray:
    """Curvature along s: zero in the canal, then raised-cosine bends separated by straights."""
    kappa = np.zeros_like(s)
    pos = cfg.entrance_canal_length + rng.uniform(0.0, cfg.straight_max)
    end = s[-1]
    k_max = 1.0 / cfg.min_radius
    while pos < end:
        length = cfg.bend_length * rng.uniform(0.7, 1.3)
        turn = math.radians(cfg.turn_max_deg) * rng.uniform(-1.0, 1.0)
        peak = 2.0 * abs(turn) / length  # raised cosine: integral = turn, peak = 2 turn / L
        if peak > k_max:  # too sharp: lengthen the bend so the radius stays >= min_radius
            length = 2.0 * abs(turn) / k_max
        inside = (s >= pos) & (s < pos + length)
        u = (s[inside] - pos) / length
        kappa[inside] += turn / length * (1.0 - np.cos(2.0 * np.pi * u))
        pos += length + rng.uniform(0.0, cfg.straight_max)
    return kappa


def _integrate(s: np.ndarray, kappa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and centreline from curvature; heading is linear between samples, so each step
    is an exact circular arc (chord = ds sinc)."""
    ds = np.diff(s)
    heading = np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    mid_heading = 0.5 * (heading[1:] + heading[:-1])
    chord = ds * np.sinc(np.diff(heading) / (2.0 * np.pi))
    steps = np.stack([np.cos(mid_heading), np.sin(mid_heading)], axis=-1) * chord[:, None]
    return heading, np.concatenate([np.zeros((1, 2)), np.cumsum(steps, axis=0)])


def _comes_near_itself(cfg: TubeConfig, s: np.ndarray, centre: np.ndarray) -> bool:
    """True if parts of the tube far apart along it come close in the plane: their walls (and
    the SDF's 0.16 m band around them) would overlap."""
    clearance = cfg.width_max + 2 * 0.16 + 0.1
    pairs = cKDTree(centre).query_pairs(clearance, output_type="ndarray")
    if len(pairs) == 0:
        return False
    far_along = np.abs(s[pairs[:, 0]] - s[pairs[:, 1]]) > 2.0 * clearance + np.pi * clearance
    return bool(far_along.any())


def generate_tube(cfg: TubeConfig) -> Tube:
    """Generate the tube for ``cfg`` (deterministic in ``cfg.seed``)."""
    rng = np.random.default_rng(cfg.seed)
    total = cfg.entrance_canal_length + cfg.length
    n = int(round(total / _DS)) + 1
    s = np.linspace(0.0, total, n)
    for _attempt in range(100):  # redraw the bends until the tube stays clear of itself
        kappa = _curvature(cfg, rng, s)
        heading, centre = _integrate(s, kappa)
        if not _comes_near_itself(cfg, s, centre):
            break
    else:
        raise ValueError("could not draw a tube that stays clear of itself: turn less")

    if cfg.wall_style == "blocky":
        return _blocky_tube(cfg, rng, s, centre, heading)
    # Width and roughness fade in over 1 m after the canal (smoothstep), so the canal is calm.
    ramp = _ramp(cfg, s)
    mid = 0.5 * (cfg.width_min + cfg.width_max)
    slow = max(_width_margin(cfg), 0.0) * _smooth_process(rng, s, cfg.width_wavelength)
    bump_l = cfg.roughness_amplitude * _smooth_process(rng, s, cfg.roughness_wavelength)
    bump_r = cfg.roughness_amplitude * _smooth_process(rng, s, cfg.roughness_wavelength)
    o_left = 0.5 * mid + ramp * (0.5 * slow + bump_l)
    o_right = 0.5 * mid + ramp * (0.5 * slow + bump_r)
    return Tube(cfg, s, centre, heading, o_left, o_right)


def _ramp(cfg: TubeConfig, s: np.ndarray) -> np.ndarray:
    """0 in the canal, smoothstep to 1 over the first metre of random tube."""
    u = np.clip((s - cfg.entrance_canal_length) / 1.0, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def _blocky_tube(
    cfg: TubeConfig,
    rng: np.random.Generator,
    s: np.ndarray,
    centre: np.ndarray,
    heading: np.ndarray,
) -> Tube:
    """Piecewise-straight walls over the centreline ``(s, centre, heading)``.

    Each wall gets its own corners at jittered arc lengths after the canal; a corner lies on
    the centreline normal at its arc length, at the offset the smooth width variation and a
    random roughness displacement give it. The wall between two corners is the straight line
    joining them. The corners' arc lengths are added to the centreline samples, so the wall
    polylines (and the SDF's zero level) have each corner exactly, and every other sample lies
    on its straight piece.
    """
    canal, total = cfg.entrance_canal_length, float(s[-1])
    n_pieces, h = _block_grid(cfg)
    corners_s = []
    for _side in (0, 1):
        jitter = rng.uniform(-0.125, 0.125, size=n_pieces - 1) * h
        inner = canal + h * np.arange(1, n_pieces) + jitter
        corners_s.append(np.concatenate([[canal], inner, [total]]))
    mid = 0.5 * (cfg.width_min + cfg.width_max)
    both = np.concatenate(corners_s)
    slow = max(_width_margin(cfg), 0.0) * _smooth_process(rng, both, cfg.width_wavelength)
    slow_l, slow_r = slow[: len(corners_s[0])], slow[len(corners_s[0]) :]
    corner_offsets = []
    for cs, sl in zip(corners_s, (slow_l, slow_r), strict=True):
        bump = cfg.roughness_amplitude * rng.uniform(-1.0, 1.0, size=len(cs))
        corner_offsets.append(0.5 * mid + _ramp(cfg, cs) * (0.5 * sl + bump))

    # Centreline samples plus every corner (samples within 1 mm of a corner give way to it).
    extra = np.unique(both)
    near = np.abs(s[:, None] - extra[None, :]).min(axis=1) < 1e-3
    s_new = np.union1d(s[~near], extra)
    base = Tube(cfg, s, centre, heading, np.zeros_like(s), np.zeros_like(s))
    c_new, th_new, _ = base._curve(s_new)
    normal = np.stack([-np.sin(th_new), np.cos(th_new)], axis=-1)

    offsets = []
    for side, cs, co in zip((1.0, -1.0), corners_s, corner_offsets, strict=True):
        idx = np.searchsorted(s_new, cs)  # corners are exact members of s_new
        v = c_new[idx] + side * normal[idx] * co[:, None]  # corner points (world)
        o = np.full_like(s_new, 0.5 * mid)
        k = np.clip(np.searchsorted(cs, s_new, side="right") - 1, 0, len(cs) - 2)
        after = s_new >= canal
        d = v[k + 1] - v[k]
        rel = v[k] - c_new
        # Offset where the normal at s meets the straight piece v_k -> v_k+1.
        num = rel[:, 0] * d[:, 1] - rel[:, 1] * d[:, 0]
        den = side * (normal[:, 0] * d[:, 1] - normal[:, 1] * d[:, 0])
        o[after] = (num / den)[after]
        o[idx] = co  # exact at the corners
        offsets.append(o)
    return Tube(cfg, s_new, c_new, th_new, offsets[0], offsets[1])


def arc_tube(length: float, radius: float, width: float, cfg: TubeConfig | None = None) -> Tube:
    """A constant-width, smooth tube of ``length`` (m) along one arc of ``radius`` (m), turning
    left from the origin along +x; ``radius = inf`` gives a straight tube. The physics tests'
    world. Friction comes from ``cfg`` (its geometry fields are not used)."""
    cfg = cfg or TubeConfig()
    n = int(round(length / _DS)) + 1
    s = np.linspace(0.0, length, n)
    if math.isfinite(radius):
        heading = s / radius
        centre = np.stack([radius * np.sin(heading), radius * (1.0 - np.cos(heading))], axis=-1)
    else:
        heading = np.zeros_like(s)
        centre = np.stack([s, np.zeros_like(s)], axis=-1)
    half = np.full_like(s, 0.5 * width)
    return Tube(cfg, s, centre, heading, half, half.copy())


def distance_to_polyline(points: np.ndarray, polyline: np.ndarray) -> np.ndarray:
    """Exact distance from each point to a polyline (nearest vertex's two segments)."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    tree = cKDTree(polyline)
    _, idx = tree.query(points, k=min(3, len(polyline)))
    idx = np.atleast_2d(idx.T).T if idx.ndim == 1 else idx
    best = np.full(len(points), np.inf)
    k = len(polyline)
    for col in range(idx.shape[1]):
        for off in (-1, 0):
            i0 = np.clip(idx[:, col] + off, 0, k - 2)
            a, b = polyline[i0], polyline[i0 + 1]
            ab = b - a
            t = np.clip(
                np.einsum("ij,ij->i", points - a, ab) / np.einsum("ij,ij->i", ab, ab), 0.0, 1.0
            )
            d = np.linalg.norm(points - (a + t[:, None] * ab), axis=-1)
            best = np.minimum(best, d)
    return best


def paper_width(tube: Tube) -> tuple[np.ndarray, np.ndarray]:
    """The paper's width at every wall vertex: distance from P to the closest point Q on the
    opposing wall. Returns ``(from_left, from_right)``."""
    return distance_to_polyline(tube.left, tube.right), distance_to_polyline(tube.right, tube.left)
