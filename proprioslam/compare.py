"""Side-by-side comparison of map output folders: the library behind `proprioslam compare`.

A researcher runs `map` with different configs, seeds or logs and wants to see, in one place,
whether the contour matches and the pose graph helped: the report figures next to each other
and the trajectories (raw, optimised, ground truth) and free-space maps drawn per run. Any mix
of folders works; a figure a run lacks is shown as "-".

This module reads no ground truth itself (layering rule 2): the caller passes a reader (the CLI
passes the evaluation package's), and ground truth is only drawn; the figures come from each
folder's report.json.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from proprioslam.atomic import atomic_write
from proprioslam.robot import compose, invert, transform_points

# The fixed report keys of DESIGN.md, in the order a reader looks at them; others follow.
REPORT_KEYS: tuple[str, ...] = (
    "termination_error_raw_m",
    "termination_error_optimised_m",
    "ate_rmse_raw_m",
    "ate_rmse_optimised_m",
    "free_space_iou_raw",
    "free_space_iou_optimised",
    "n_samples",
    "duration_s",
    "n_reference_points",
    "n_stable_poses",
    "n_matches",
    "n_matches_rejected",
    "path_length_raw_m",
    "timing_s",
)
MISSING = "-"


class CompareError(Exception):
    """A folder cannot be compared; the message is one line, for the user."""


@dataclass
class GroundTruthTrack:
    """Ground-truth robot trajectory and walls, in the estimator's world frame."""

    t: np.ndarray  # (M,)
    poses: np.ndarray  # (M, 3)
    walls: list[np.ndarray] = field(default_factory=list)


@dataclass
class RunOutputs:
    """What one map output folder holds, as arrays (poses are (x, y, theta))."""

    path: Path
    name: str
    report: dict[str, Any]
    t: np.ndarray | None = None
    trajectory_raw: np.ndarray | None = None
    trajectory_optimised: np.ndarray | None = None
    free_space_raw: Any = None  # shapely geometry or None
    free_space_optimised: Any = None
    contacts_optimised: np.ndarray | None = None  # (C, 2)
    ground_truth: GroundTruthTrack | None = None
    notes: list[str] = field(default_factory=list)  # why something is not drawn


# ---------------------------------------------------------------------------- reading
def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a planar TUM trajectory (`t x y z qx qy qz qw`) into times and (x, y, theta)."""
    path = Path(path)
    rows = []
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise CompareError(f"cannot read {path}: {exc.strerror or exc}") from None
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 8:
            raise CompareError(f"{path}:{n}: expected 8 columns (t x y z qx qy qz qw)")
        try:
            rows.append([float(v) for v in parts])
        except ValueError:
            raise CompareError(f"{path}:{n}: not a number") from None
    if not rows:
        raise CompareError(f"{path}: empty trajectory")
    a = np.asarray(rows)
    if not np.isfinite(a).all():
        raise CompareError(f"{path}: non-finite values")
    # Planar rotation about z: q = (0, 0, sin(theta/2), cos(theta/2)).
    theta = 2.0 * np.arctan2(a[:, 6], a[:, 7])
    theta = (theta + np.pi) % (2.0 * np.pi) - np.pi
    return a[:, 0], np.column_stack([a[:, 1], a[:, 2], theta])


def _estimate_of(props: dict[str, Any]) -> str:
    """Which estimate a feature belongs to: its `estimate` property (export.py), else its name."""
    estimate = props.get("estimate")
    if isinstance(estimate, str):
        return "raw" if estimate.lower() == "raw" else "optimised"
    name = str(props.get("layer", "")).lower()
    return "raw" if "raw" in name else "optimised"


@dataclass
class MapFeatures:
    """The parts of map.geojson that `compare` draws, per estimate ("raw", "optimised")."""

    free_space: dict[str, Any] = field(default_factory=dict)  # shapely geometry
    contacts: dict[str, np.ndarray] = field(default_factory=dict)  # (C, 2)


def read_map(path: str | Path) -> MapFeatures:
    """Free-space polygons and contact points of map.geojson, by estimate.

    Features carry `layer` ("free_space", "contacts", ...) and `estimate` ("raw" or
    "optimised") properties, as `proprioslam.export` writes them; other layers are ignored.
    """
    from shapely.geometry import shape
    from shapely.ops import unary_union

    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CompareError(f"cannot read {path}: {exc}") from None
    if not isinstance(data, dict) or data.get("type") != "FeatureCollection":
        raise CompareError(f"{path}: not a GeoJSON FeatureCollection")
    polys: dict[str, list[Any]] = {}
    points: dict[str, list[np.ndarray]] = {}
    for feat in data.get("features") or []:
        if not isinstance(feat, dict):
            continue
        geom = feat.get("geometry") or {}
        props = feat.get("properties") or {}
        layer = str(props.get("layer", "")).lower()
        estimate = _estimate_of(props)
        try:
            if "free" in layer and geom.get("type") in ("Polygon", "MultiPolygon"):
                polys.setdefault(estimate, []).append(shape(geom))
            elif layer.startswith("contact") and geom.get("type") in ("Point", "MultiPoint"):
                xy = np.asarray(
                    shape(geom).coords
                    if geom["type"] == "Point"
                    else [p.coords[0] for p in shape(geom).geoms],
                    dtype=float,
                )
                points.setdefault(estimate, []).append(xy.reshape(-1, 2))
        except Exception as exc:  # shapely raises several types for malformed coordinates
            raise CompareError(f"{path}: bad {layer or 'feature'} geometry: {exc}") from None
    return MapFeatures(
        free_space={k: unary_union(v) for k, v in polys.items()},
        contacts={k: np.concatenate(v) for k, v in points.items()},
    )


def ground_truth_track(gt: Any, t0: float | None = None) -> GroundTruthTrack | None:
    """A log's ground-truth robot trajectory and walls in the estimator's frame, or None.

    `gt` is what the evaluation package's reader returns (`t`, `segment_poses` (M, n, 3) and
    `walls` in the world frame). The estimator's world frame is the robot pose at the first
    sample (DESIGN.md), so ground truth is aligned on its pose nearest to the first time `t0`.
    """
    if gt is None or len(gt.t) == 0:
        return None
    poses_all = np.asarray(gt.segment_poses, dtype=float)
    middle = poses_all.shape[1] // 2
    world = poses_all[:, middle, :]
    k0 = 0 if t0 is None else int(np.argmin(np.abs(np.asarray(gt.t) - t0)))
    to_est = invert(world[k0])
    poses = compose(to_est, world)
    walls = [transform_points(to_est, np.asarray(w, dtype=float)) for w in gt.walls or []]
    return GroundTruthTrack(t=np.asarray(gt.t, dtype=float), poses=poses, walls=walls)


GroundTruthReader = Callable[[Path], Any]


def load_run(
    folder: str | Path, *, ground_truth_reader: GroundTruthReader | None = None
) -> RunOutputs:
    """Read one map output folder; a folder without a readable report.json is an error.

    With `ground_truth_reader`, the log named by report.json's `log_path` is read for ground
    truth to draw; a missing or unreadable log is a note, not an error.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CompareError(f"not a folder: {folder}")
    report_path = folder / "report.json"
    if not report_path.is_file():
        raise CompareError(f"not a map output folder (no report.json): {folder}")
    try:
        report = json.loads(report_path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise CompareError(f"cannot read {report_path}: {exc}") from None
    if not isinstance(report, dict):
        raise CompareError(f"{report_path}: expected a JSON object")
    run = RunOutputs(path=folder, name=folder.name or str(folder), report=report)
    for which in ("raw", "optimised"):
        tum = folder / f"trajectory_{which}.tum"
        if tum.is_file():
            t, poses = read_tum(tum)
            setattr(run, f"trajectory_{which}", poses)
            run.t = t if run.t is None else run.t
        else:
            run.notes.append(f"no {tum.name}")
    geo = folder / "map.geojson"
    if geo.is_file():
        features = read_map(geo)
        run.free_space_raw = features.free_space.get("raw")
        run.free_space_optimised = features.free_space.get("optimised")
        run.contacts_optimised = features.contacts.get("optimised")
    else:
        run.notes.append("no map.geojson")
    log_path = report.get("log_path")
    if ground_truth_reader is not None and log_path:
        log = Path(log_path)
        if not log.is_absolute() and not log.exists():
            log = folder / log  # a relative path may be relative to the folder
        if log.is_file():
            try:
                gt = ground_truth_reader(log)
                run.ground_truth = ground_truth_track(
                    gt, None if run.t is None else float(run.t[0])
                )
            except Exception as exc:  # a broken log must not stop the comparison
                run.notes.append(f"ground truth unreadable: {str(exc).splitlines()[0]}")
            else:
                if run.ground_truth is None:
                    run.notes.append("log has no ground truth")
        else:
            run.notes.append(f"log not found: {log_path}")
    return run


def load_runs(
    folders: Iterable[str | Path], *, ground_truth_reader: GroundTruthReader | None = None
) -> list[RunOutputs]:
    """Read several folders; columns get unique names (the shortest distinguishing path)."""
    runs = [load_run(f, ground_truth_reader=ground_truth_reader) for f in folders]
    if not runs:
        raise CompareError("no folders given")
    names = [r.name for r in runs]
    if len(set(names)) < len(names):
        for r in runs:
            parts = r.path.resolve().parts
            r.name = "/".join(parts[-2:]) if len(parts) > 1 else r.name
        if len({r.name for r in runs}) < len(runs):
            for i, r in enumerate(runs):
                r.name = f"{i + 1}:{r.name}"
    return runs


# ---------------------------------------------------------------------------- table
def flatten_report(report: dict[str, Any]) -> dict[str, Any]:
    """Scalar figures of a report, nested dicts as dotted keys, `timing_s` also as a total."""
    flat: dict[str, Any] = {}

    def visit(prefix: str, value: Any) -> None:
        if isinstance(value, dict):
            for k, v in value.items():
                visit(f"{prefix}.{k}" if prefix else str(k), v)
        elif isinstance(value, list):
            flat[f"{prefix} (count)"] = len(value)
        else:
            flat[prefix] = value

    for key, value in report.items():
        if key == "timing_s" and isinstance(value, dict):
            nums = [v for v in value.values() if isinstance(v, int | float)]
            flat["timing_s"] = float(sum(nums))
            for k, v in value.items():
                flat[f"timing_s.{k}"] = v
        else:
            visit(key, value)
    return flat


def figure_keys(reports: Sequence[dict[str, Any]]) -> list[str]:
    """Row order: the fixed keys of DESIGN.md first, then every other key, sorted."""
    present: set[str] = set()
    for r in reports:
        present.update(r)
    head = [k for k in REPORT_KEYS if k in present]
    rest = sorted(present - set(head))
    # Stage timings read better right after the total.
    timings = [k for k in rest if k.startswith("timing_s.")]
    rest = [k for k in rest if not k.startswith("timing_s.")]
    if "timing_s" in head:
        i = head.index("timing_s") + 1
        head[i:i] = timings
    else:
        rest = timings + rest
    return head + rest


def format_value(value: Any) -> str:
    """Figures as a reader wants them: ints whole, floats to 4 significant digits."""
    if value is None:
        return MISSING
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return str(value)
        return f"{value:.4g}"
    return str(value)


def comparison_rows(runs: Sequence[RunOutputs]) -> tuple[list[str], list[list[str]]]:
    """The table as plain strings: figure names and, per figure, one cell per run."""
    flats = [flatten_report(r.report) for r in runs]
    keys = figure_keys(flats)
    rows = [[format_value(f.get(k)) if k in f else MISSING for f in flats] for k in keys]
    return keys, rows


def comparison_table(runs: Sequence[RunOutputs]) -> Any:
    """A rich Table: one row per report figure, one column per run."""
    from rich.table import Table

    keys, rows = comparison_rows(runs)
    table = Table(title="report figures", show_lines=False)
    # Figure names stay whole (they are what the reader looks up); run names fold instead.
    width = max((len(k) for k in keys), default=6)
    table.add_column("figure", style="bold", no_wrap=True, min_width=min(width, 32), max_width=32)
    for r in runs:
        table.add_column(r.name, justify="right", overflow="fold")
    for key, cells in zip(keys, rows, strict=True):
        table.add_row(key, *cells)
    return table


# ---------------------------------------------------------------------------- plots
def draw_polygons(ax: Any, geom: Any, **style: Any) -> bool:
    """Fill a shapely (Multi)Polygon, holes left open; returns whether anything was drawn."""
    from matplotlib.patches import PathPatch
    from matplotlib.path import Path as MplPath
    from shapely.geometry.polygon import orient

    if geom is None or geom.is_empty:
        return False
    paths = []
    for poly in getattr(geom, "geoms", [geom]):
        if poly.geom_type != "Polygon" or poly.is_empty:
            continue
        poly = orient(poly, 1.0)  # exterior CCW, holes CW: non-zero winding leaves holes open
        rings = [poly.exterior, *poly.interiors]
        paths.extend(MplPath(np.asarray(r.coords)[:, :2], closed=True) for r in rings)
    if not paths:
        return False
    patch = PathPatch(MplPath.make_compound_path(*paths), **style)
    ax.add_patch(patch)
    ax.update_datalim(patch.get_path().vertices)
    ax.autoscale_view()
    return True


def plot_comparison(runs: Sequence[RunOutputs], out: str | Path) -> Path:
    """Draw every run's trajectories (top row) and free-space maps (bottom row) into a PNG."""
    # a Figure on its own Agg canvas: no pyplot state, no global backend switch
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    out = Path(out)
    n = len(runs)
    fig = Figure(figsize=(4.5 * n, 8.0))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, n, squeeze=False)
    for col, run in enumerate(runs):
        ax_t, ax_m = axes[0, col], axes[1, col]
        gt = run.ground_truth
        if gt is not None:
            for wall in gt.walls:
                ax_t.plot(wall[:, 0], wall[:, 1], color="0.6", lw=0.8)
                ax_m.plot(wall[:, 0], wall[:, 1], color="0.3", lw=0.8)
            ax_t.plot(gt.poses[:, 0], gt.poses[:, 1], "k--", lw=0.9, zorder=3, label="ground truth")
        if run.trajectory_raw is not None:
            p = run.trajectory_raw
            ax_t.plot(p[:, 0], p[:, 1], color="tab:red", lw=1.0, label="raw")
        if run.trajectory_optimised is not None:
            p = run.trajectory_optimised
            ax_t.plot(p[:, 0], p[:, 1], color="tab:blue", lw=1.0, label="optimised")
        drew = draw_polygons(
            ax_m, run.free_space_raw, color="tab:red", alpha=0.35, lw=0, label="free (raw)"
        )
        drew |= draw_polygons(
            ax_m,
            run.free_space_optimised,
            color="tab:blue",
            alpha=0.35,
            lw=0,
            label="free (optimised)",
        )
        te = (
            run.report.get("termination_error_raw_m"),
            run.report.get("termination_error_optimised_m"),
        )
        title = run.name
        if all(isinstance(v, int | float) for v in te):
            title += f"\ntermination error {te[0]:.3f} -> {te[1]:.3f} m"
        ax_t.set_title(title, fontsize=9)
        ax_m.set_title("free space (self-occupancy)", fontsize=9)
        for ax in (ax_t, ax_m):
            ax.set_aspect("equal", adjustable="datalim")
            ax.set_xlabel("x (m)")
            ax.set_ylabel("y (m)")
            ax.grid(True, lw=0.3)
        if ax_t.lines:
            ax_t.legend(fontsize=7, loc="best")
        else:
            ax_t.text(0.5, 0.5, "no trajectory", ha="center", transform=ax_t.transAxes)
        if drew:
            ax_m.legend(fontsize=7, loc="best")
        else:
            ax_m.text(0.5, 0.5, "no free-space map", ha="center", transform=ax_m.transAxes)
    fig.tight_layout()
    save_figure(fig, out)
    return out


def save_figure(fig: Any, out: str | Path, dpi: int = 110) -> Path:
    """Save a matplotlib figure as PNG atomically (temp file in the same folder, rename)."""
    return atomic_write(out, lambda fh: fig.savefig(fh, format="png", dpi=dpi))
