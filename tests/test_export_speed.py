"""write_result_layers draws the PNG on a second thread: same files as one after the other, and
an error in either thread reaches the caller."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import shapely

from proprioslam import export
from proprioslam.occupancy_grid import GridConfig, build_grid


def _result():
    traj = np.column_stack(
        [np.linspace(0, 2, 60), 0.1 * np.sin(np.linspace(0, 3, 60)), np.zeros(60)]
    )
    free = shapely.box(-0.2, -0.2, 2.2, 0.2)
    contacts = np.array([[0.5, 0.2], [1.5, -0.2]])
    body = np.column_stack([np.linspace(-1, 1, 10), np.full(10, 0.2)])
    sp = SimpleNamespace(
        index=10, contours=SimpleNamespace(peaks=body, troughs=-body, centre=np.zeros((0, 2)))
    )
    return SimpleNamespace(
        free_space_raw=free,
        free_space_optimised=free,
        contacts_raw=contacts,
        contacts_optimised=contacts,
        trajectory_raw=traj + 0.01,
        trajectory_optimised=traj,
        node_samples=np.array([0, 10, 59]),
        stable_poses=[sp],
        node_poses_raw=np.array([[0, 0, 0], [1.0, 0, 0], [2, 0, 0]]),
        node_poses_optimised=np.array([[0, 0, 0], [1.0, 0.1, 0.2], [2, 0, 0]]),
        grid=build_grid(free, contacts, GridConfig()),
        run=SimpleNamespace(t=np.linspace(0, 5.9, 60)),
    )


def test_threaded_layers_equal_the_writers_called_in_turn(tmp_path):
    result = _result()
    threaded, serial = tmp_path / "threaded", tmp_path / "serial"
    threaded.mkdir()
    serial.mkdir()
    paths = export.write_result_layers(threaded, result)
    assert [p.name for p in paths] == ["map.geojson", "occupancy.png", "occupancy.npz", "map.mcap"]
    raw, opt = export.layers_from_result(result)
    trajs = {"optimised": opt.trajectory, "raw": raw.trajectory}
    export.write_geojson(serial / "map.geojson", [raw, opt])
    export.write_occupancy_png(serial / "occupancy.png", result.grid, trajs, opt.contacts)
    export.write_occupancy_npz(serial / "occupancy.npz", result.grid)
    export.write_map_mcap(
        serial / "map.mcap", trajs, result.run.t, result.grid, opt.contacts, opt.contours
    )
    for name in ("map.geojson", "occupancy.png", "occupancy.npz", "map.mcap"):
        assert (threaded / name).read_bytes() == (serial / name).read_bytes(), name


@pytest.mark.parametrize("broken", ["write_occupancy_png", "write_map_mcap"])
def test_an_error_in_either_thread_reaches_the_caller(tmp_path, monkeypatch, broken):
    def fail(*args, **kwargs):
        raise OSError(f"{broken}: disk full")

    monkeypatch.setattr(export, broken, fail)
    with pytest.raises(OSError, match=f"{broken}: disk full"):
        export.write_result_layers(tmp_path, _result())
