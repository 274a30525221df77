"""Map output files: they load with the ordinary tools and carry the expected layers."""

from __future__ import annotations

import base64
import json
from types import SimpleNamespace

import matplotlib.image
import numpy as np
import pytest
import shapely
from mcap.reader import make_reader
from shapely.geometry import shape

from proprioslam import export
from proprioslam.export import MapLayers
from proprioslam.occupancy_grid import GridConfig, build_grid


@pytest.fixture
def layers():
    traj = np.column_stack(
        [np.linspace(0, 2, 50), 0.1 * np.sin(np.linspace(0, 3, 50)), np.linspace(0, 0.5, 50)]
    )
    free = shapely.box(-0.2, -0.2, 2.2, 0.2).difference(shapely.box(1.0, -0.05, 1.2, 0.05))
    contacts = np.array([[0.5, 0.2], [1.5, -0.2], [2.0, 0.2]])
    contours = {
        "peaks": [np.column_stack([np.linspace(0, 2, 20), np.full(20, 0.2)])],
        "troughs": [np.column_stack([np.linspace(0, 2, 20), np.full(20, -0.2)])],
    }
    raw = MapLayers("raw", free, contacts + 0.01, traj + 0.01, contours)
    opt = MapLayers("optimised", free, contacts, traj, contours)
    return raw, opt


def _no_temp_files(folder):
    return [p.name for p in folder.iterdir() if p.name.startswith(".")] == []


def test_tum_lines(tmp_path):
    t = np.array([0.0, 0.5])
    poses = np.array([[1.0, 2.0, 0.0], [3.0, -1.0, np.pi / 2]])
    path = export.write_tum(tmp_path / "traj.tum", t, poses)
    rows = np.loadtxt(path)
    assert rows.shape == (2, 8)
    assert np.allclose(rows[:, 1:3], poses[:, :2]) and np.all(rows[:, 3] == 0)
    # yaw as a unit quaternion about z
    assert np.allclose(rows[1, 4:], [0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    assert np.allclose(2 * np.arctan2(rows[:, 6], rows[:, 7]), poses[:, 2])
    assert _no_temp_files(tmp_path)
    with pytest.raises(ValueError, match="rows"):
        export.write_tum(tmp_path / "bad.tum", t, poses[:1])
    assert not (tmp_path / "bad.tum").exists()


def test_geojson_loads_with_shapely_and_has_every_layer(tmp_path, layers):
    path = export.write_geojson(tmp_path / "map.geojson", layers)
    doc = json.loads(path.read_text())
    assert doc["type"] == "FeatureCollection"
    kinds = {(f["properties"]["layer"], f["properties"]["estimate"]) for f in doc["features"]}
    for est in ("raw", "optimised"):
        for layer in ("free_space", "contacts", "contours", "trajectory"):
            assert (layer, est) in kinds
    by = {
        (f["properties"]["layer"], f["properties"]["estimate"], f["properties"].get("kind")): shape(
            f["geometry"]
        )
        for f in doc["features"]
    }
    free = by[("free_space", "optimised", None)]
    assert free.area == pytest.approx(layers[1].free_space.area, rel=1e-6)
    assert len(free.interiors) == 1  # the hole survives
    pts = by[("contacts", "raw", None)]
    assert np.allclose(shapely.get_coordinates(pts), layers[0].contacts)
    assert by[("contours", "optimised", "peaks")].geom_type == "MultiLineString"
    line = by[("trajectory", "optimised", None)]
    assert np.allclose(shapely.get_coordinates(line), layers[1].trajectory[:, :2], atol=1e-6)


def test_occupancy_png_and_npz(tmp_path, layers):
    raw, opt = layers
    grid = build_grid(opt.free_space, opt.contacts, GridConfig())
    png = export.write_occupancy_png(
        tmp_path / "occupancy.png",
        grid,
        {"optimised": opt.trajectory, "raw": raw.trajectory},
        opt.contacts,
        dpi=80,
    )
    img = matplotlib.image.imread(png)
    assert img.ndim == 3 and img.shape[0] > 200 and img.shape[1] > 700
    rgb = img[..., :3].reshape(-1, 3)
    # the three cell states and a trajectory colour all appear in the picture
    assert np.any(np.all(np.isclose(rgb, 1.0, atol=0.02), axis=1))  # free: white
    assert np.any(np.all(np.isclose(rgb, 0xB0 / 255, atol=0.02), axis=1))  # unknown: grey
    assert np.any(np.all(rgb < 0.05, axis=1))  # contacts: black cells
    orange = np.array([0xFF, 0x7F, 0x0E]) / 255
    assert np.any(np.all(np.isclose(rgb, orange, atol=0.05), axis=1))  # raw trajectory
    npz = np.load(export.write_occupancy_npz(tmp_path / "occupancy.npz", grid))
    assert np.array_equal(npz["grid"], grid.grid) and npz["grid"].dtype == np.int8
    assert np.allclose(npz["origin"], grid.origin) and float(npz["resolution"]) == 0.05
    assert _no_temp_files(tmp_path)


def test_map_mcap_reads_back_with_foxglove_schemas(tmp_path, layers):
    raw, opt = layers
    grid = build_grid(opt.free_space, opt.contacts, GridConfig())
    t = np.linspace(0.0, 4.9, 50)
    path = export.write_map_mcap(
        tmp_path / "map.mcap",
        {"optimised": opt.trajectory, "raw": raw.trajectory},
        t,
        grid,
        opt.contacts,
        opt.contours,
    )
    seen: dict[str, tuple[str, list]] = {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count > 0
        for schema, channel, message in reader.iter_messages():
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            json.loads(schema.data)
            seen.setdefault(channel.topic, (schema.name, []))[1].append(json.loads(message.data))
    assert seen["/map/trajectory_optimised"][0] == "foxglove.PosesInFrame"
    assert seen["/map/trajectory_raw"][0] == "foxglove.PosesInFrame"
    assert seen["/map/pose_optimised"][0] == "foxglove.PoseInFrame"
    assert seen["/map/grid"][0] == "foxglove.Grid"
    assert seen["/map/contacts"][0] == "foxglove.SceneUpdate"
    assert seen["/map/contours"][0] == "foxglove.SceneUpdate"
    poses = seen["/map/trajectory_optimised"][1][0]["poses"]
    assert len(poses) == 50 and poses[-1]["position"]["x"] == pytest.approx(2.0)
    assert len(seen["/map/pose_optimised"][1]) == 50  # 10 Hz over 5 s at 10 Hz samples
    g = seen["/map/grid"][1][0]
    data = np.frombuffer(base64.b64decode(g["data"]), dtype=np.int8)
    h, w = grid.shape
    assert g["column_count"] == w and g["row_stride"] == w and data.size == h * w
    assert np.array_equal(data.reshape(h, w), grid.grid)
    assert g["pose"]["position"]["x"] == pytest.approx(grid.origin[0])
    spheres = seen["/map/contacts"][1][0]["entities"][0]["spheres"]
    assert len(spheres) == 3
    lines = [e["lines"] for e in seen["/map/contours"][1][0]["entities"]]
    assert sum(len(x) for x in lines) == 2
    assert _no_temp_files(tmp_path)


def test_failed_write_leaves_nothing(tmp_path):
    def boom(f):
        f.write(b"partial")
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError):
        export.atomic_write(tmp_path / "out.bin", boom)
    assert list(tmp_path.iterdir()) == []


def test_result_hook_writes_all_map_files(tmp_path, layers):
    raw, opt = layers
    grid = build_grid(opt.free_space, opt.contacts, GridConfig())
    body = np.column_stack([np.linspace(-1, 1, 10), np.full(10, 0.2)])
    sp = SimpleNamespace(
        index=10, contours=SimpleNamespace(peaks=body, troughs=-body, centre=np.zeros((0, 2)))
    )
    result = SimpleNamespace(
        free_space_raw=raw.free_space,
        free_space_optimised=opt.free_space,
        contacts_raw=raw.contacts,
        contacts_optimised=opt.contacts,
        trajectory_raw=raw.trajectory,
        trajectory_optimised=opt.trajectory,
        node_samples=np.array([0, 10, 49]),
        stable_poses=[sp],
        node_poses_raw=np.array([[0, 0, 0], [1.0, 0, 0], [2, 0, 0]]),
        node_poses_optimised=np.array([[0, 0, 0], [1.0, 0.5, np.pi / 2], [2, 0, 0]]),
        grid=grid,
        run=SimpleNamespace(t=np.linspace(0, 4.9, 50)),
    )
    export.write_result_layers(tmp_path, result)
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["map.geojson", "map.mcap", "occupancy.npz", "occupancy.png"]
    doc = json.loads((tmp_path / "map.geojson").read_text())
    peaks = [
        shape(f["geometry"])
        for f in doc["features"]
        if f["properties"].get("kind") == "peaks" and f["properties"]["estimate"] == "optimised"
    ]
    # the stable pose's contour is placed by its optimised node pose (rotated a quarter turn)
    xy = shapely.get_coordinates(peaks[0])
    assert np.allclose(xy[:, 0], 1.0 - 0.2) and np.allclose(xy[[0, -1], 1], [-0.5, 1.5])


def test_fast_writers_match_the_plain_formatting():
    # TUM: the same characters as formatting every field of every row separately
    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0, 100, 200))
    poses = np.column_stack([rng.normal(0, 20, 200), rng.normal(0, 20, 200), rng.normal(0, 3, 200)])
    poses[0] = [-0.0, 0.0, -0.0]
    half = 0.5 * poses[:, 2]
    z = np.zeros_like(half)
    table = np.column_stack([t, poses[:, 0], poses[:, 1], z, z, z, np.sin(half), np.cos(half)])
    plain = "".join(
        f"{r[0]:.9f} {r[1]:.9f} {r[2]:.9f} {r[3]:.1f} {r[4]:.1f} {r[5]:.1f} {r[6]:.9f} {r[7]:.9f}\n"
        for r in table
    )
    import tempfile
    from pathlib import Path

    with tempfile.TemporaryDirectory() as tmp:
        assert export.write_tum(Path(tmp) / "a.tum", t, poses).read_text() == plain
    # map.mcap poses: valid JSON with _pose_msg's fields, to 1e-6 m and 1e-9 (quaternion)
    texts = export._pose_json(poses)
    for text, p in zip(texts, poses, strict=True):
        got, want = json.loads(text), export._pose_msg(p)
        assert got.keys() == want.keys()
        for part in ("position", "orientation"):
            assert got[part].keys() == want[part].keys()
            tol = 5e-7 if part == "position" else 5e-10
            for k, v in want[part].items():
                assert got[part][k] == pytest.approx(v, abs=tol)
    # non-finite poses still give the plain json spelling (NaN), not "nan"
    bad = poses[:2].copy()
    bad[1, 0] = np.nan
    assert "NaN" in export._pose_json(bad)[1]
