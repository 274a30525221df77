"""The notebook must never rot: it is executed here, on a fixture folder and on the demo map."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOK = ROOT / "notebooks" / "compare_trajectories.ipynb"
DEMO_LOG = ROOT / "logs" / "demo.mcap"


def execute(map_dir: Path, monkeypatch: pytest.MonkeyPatch) -> nbformat.NotebookNode:
    from nbclient import NotebookClient

    nb = nbformat.read(NOTEBOOK, as_version=4)
    monkeypatch.setenv("PROPRIOSLAM_MAP_DIR", str(map_dir))
    client = NotebookClient(
        nb,
        timeout=180,
        kernel_name="python3",
        resources={"metadata": {"path": str(NOTEBOOK.parent)}},
    )
    client.execute()
    return nb


def outputs(nb: nbformat.NotebookNode) -> tuple[str, int]:
    """All text the cells printed, and how many images they drew."""
    text, images = [], 0
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.get("output_type") == "stream":
                text.append(out["text"])
            images += "image/png" in out.get("data", {})
    return "".join(text), images


def test_notebook_is_stored_with_outputs_cleared() -> None:
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert code and all(c.outputs == [] and c.execution_count is None for c in code)
    assert any("parameters" in c.metadata.get("tags", []) for c in code)


def test_notebook_runs_on_a_fixture_folder(tmp_path: Path, monkeypatch) -> None:
    pytest.importorskip(
        "proprioslam.evaluation.ground_truth",
        reason="evaluation's ground-truth reader not there yet",
    )
    from test_compare import FULL_REPORT, make_folder

    d = make_folder(tmp_path, "a", FULL_REPORT)
    text, images = outputs(execute(d, monkeypatch))
    assert "ground truth: no" in text
    assert "termination_error_optimised_m    0.0516" in text
    assert images == 2  # Fig. 9 and Fig. 8 panels; no error plot without ground truth


def test_notebook_runs_on_the_demo_map(tmp_path: Path, monkeypatch) -> None:
    if not DEMO_LOG.is_file():
        pytest.skip(f"{DEMO_LOG.relative_to(ROOT)} does not exist yet (bundled demo log)")
    out = tmp_path / "demo"
    subprocess.run(
        [str(Path(sys.executable).parent / "proprioslam"), "map", str(DEMO_LOG), "--out", str(out)],
        check=True,
        capture_output=True,
        cwd=ROOT,
    )
    text, images = outputs(execute(out, monkeypatch))
    assert "samples" in text
    assert images >= 2
