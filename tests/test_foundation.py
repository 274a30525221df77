"""The architecture's layering rules (DESIGN.md) and the package's front door."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "proprioslam"


def _imports(path: Path) -> list[tuple[str, bool]]:
    """Top-level module names imported by a file, with whether the import is inside a function."""
    tree = ast.parse(path.read_text())
    found: list[tuple[str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            inside = in_function or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef)
            if isinstance(child, ast.Import):
                found.extend((a.name.split(".")[0], inside) for a in child.names)
            elif isinstance(child, ast.ImportFrom) and child.module and child.level == 0:
                found.append((child.module.split(".")[0], inside))
            visit(child, inside)

    visit(tree, False)
    return found


def _package_files() -> list[Path]:
    return sorted(PKG.rglob("*.py"))


def test_import_does_not_pull_in_pybullet_or_sim() -> None:
    code = (
        "import sys, proprioslam\n"
        "print(any(m.split('.')[0] in ('pybullet', 'sim') for m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_cli_import_does_not_pull_in_pybullet() -> None:
    code = "import sys, proprioslam.cli; print('pybullet' in sys.modules or 'sim' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


def test_estimator_never_imports_pybullet_or_sim() -> None:
    for path in _package_files():
        for name, in_function in _imports(path):
            if name in ("pybullet", "pybullet_data", "sim"):
                assert path.name == "cli.py" and in_function, (
                    f"{path.relative_to(ROOT)} imports {name} (only cli.py may, lazily)"
                )


def test_only_pose_graph_imports_gtsam() -> None:
    offenders = [
        str(p.relative_to(ROOT))
        for p in _package_files()
        if p.name != "pose_graph.py" and any(n == "gtsam" for n, _ in _imports(p))
    ]
    assert offenders == []


def test_only_evaluation_reads_ground_truth_topics() -> None:
    """Ground-truth topic names may appear only in evaluation code and the log writer."""
    allowed = {"runlog.py"}  # the writer defines the names; its reader never returns them
    for path in _package_files():
        if "evaluation" in path.parts or path.name in allowed:
            continue
        text = path.read_text()
        assert "/ground_truth" not in text, f"{path.relative_to(ROOT)} mentions ground truth"
        assert "read_ground_truth" not in text or path.name == "cli.py", path


def test_version_command(capsys: pytest.CaptureFixture[str]) -> None:
    from cli_run import run_cli

    from proprioslam import __version__

    result = run_cli(capsys, "--version")
    assert result.exit_code == 0
    assert __version__ in result.output
