"""The walk-through notebooks: generated from ``notebooks/build.py``, stored without outputs,
and executed here on a fresh kernel (nbclient, kernel ``python3``; jupyter_client runs a
kernelspec whose argv starts with ``python`` with this test's own interpreter).

Each notebook asserts its own claims (fit within 5σ of the truth, held-out check passes,
calibrated drift far below the uncalibrated one), so a cell error fails the test.
"""

from __future__ import annotations

import runpy
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"
BUILD = runpy.run_path(str(NOTEBOOKS / "build.py"))
TIMEOUT_S = 60  # per cell


def test_notebooks_match_their_generator() -> None:
    for name in BUILD["NOTEBOOKS"]:
        stored = (NOTEBOOKS / name).read_text(encoding="utf-8")
        assert stored == nbformat.writes(BUILD["build"](name)) + "\n", (
            f"{name} differs from notebooks/build.py: run python notebooks/build.py")


def test_notebooks_are_stripped() -> None:
    for name in BUILD["NOTEBOOKS"]:
        nb = nbformat.read(NOTEBOOKS / name, as_version=4)
        for cell in nb.cells:
            if cell.cell_type == "code":
                assert cell.outputs == [] and cell.execution_count is None, name


@pytest.mark.parametrize("name", sorted(BUILD["NOTEBOOKS"]))
def test_notebook_runs(name: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from jupyter_client.kernelspec import KernelSpecManager, NoSuchKernel

    try:
        KernelSpecManager().get_kernel_spec("python3")
    except NoSuchKernel:  # pragma: no cover - ipykernel ships it
        pytest.fail("no 'python3' kernelspec: pip install ipykernel")
    monkeypatch.setenv("MPLBACKEND", "Agg")  # the kernel inherits it: headless figures
    nb = nbformat.read(NOTEBOOKS / name, as_version=4)
    client = nbclient.NotebookClient(nb, kernel_name="python3", timeout=TIMEOUT_S,
                                     resources={"metadata": {"path": str(tmp_path)}})
    t0 = time.perf_counter()
    client.execute()
    elapsed = time.perf_counter() - t0
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
              if o.output_type == "error"]
    assert not errors
    assert list(tmp_path.iterdir()) == [], f"{name} wrote files into its working folder"
    assert elapsed < 60, f"{name} took {elapsed:.0f} s"
