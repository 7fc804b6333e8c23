"""notebooks/tour.ipynb runs top to bottom, shortened, printing no error and no warning.

The tour is stored without outputs. The test runs it with nbclient in an IPython kernel
of this interpreter (not whichever "python3" kernel Jupyter would find), with a
cell injected after the one tagged "parameters" that sets ``QUICK = True`` (papermill's
convention): shorter runs, a shorter MPC horizon, fewer campaign draws. A cell that
raises fails the test, and so does anything a cell writes to stderr (warnings go there).
"""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from ipykernel.kernelspec import write_kernel_spec
from jupyter_client.kernelspec import KernelSpecManager
from jupyter_client.manager import KernelManager
from nbclient import NotebookClient
from nbclient.exceptions import CellExecutionError
from nbformat.v4 import new_code_cell, new_notebook

ROOT = Path(__file__).resolve().parents[1]
TOUR = ROOT / "notebooks" / "tour.ipynb"
QUICK_CELL = "QUICK = True  # injected by tests/test_notebook.py"
KERNEL = "flexarm-test"
CELL_TIMEOUT_S = 120


def execute(notebook: nbformat.NotebookNode, cwd: Path, kernels: Path) -> list[str]:
    """Run ``notebook`` in place, working in ``cwd``, in the kernel of the folder of
    kernel specs ``kernels``; the stderr output of each cell that wrote any. Raises
    CellExecutionError on a cell's error."""
    specs = KernelSpecManager(kernel_dirs=[str(kernels)])
    manager = KernelManager(kernel_name=KERNEL, kernel_spec_manager=specs)
    client = NotebookClient(
        notebook,
        km=manager,
        timeout=CELL_TIMEOUT_S,
        resources={"metadata": {"path": str(cwd)}},
    )
    client.execute()
    return [
        f"cell {index}: {output.text}"
        for index, cell in enumerate(notebook.cells)
        if cell.cell_type == "code"
        for output in cell.outputs
        if output.output_type == "stream" and output.name == "stderr"
    ]


def quick_tour() -> nbformat.NotebookNode:
    """The tour with ``QUICK = True`` injected after its parameters cell."""
    notebook = nbformat.read(TOUR, as_version=4)
    tagged = [
        i for i, cell in enumerate(notebook.cells) if "parameters" in cell.metadata.get("tags", [])
    ]
    assert len(tagged) == 1, "the tour needs one cell tagged 'parameters'"
    assert "QUICK = False" in notebook.cells[tagged[0]].source
    notebook.cells.insert(tagged[0] + 1, new_code_cell(QUICK_CELL))
    return notebook


@pytest.fixture(scope="module")
def kernels(tmp_path_factory) -> Path:
    """A folder holding one kernel spec: IPython on this interpreter (sys.executable)."""
    folder = tmp_path_factory.mktemp("kernels")
    write_kernel_spec(folder / KERNEL, python_arguments=["-Xfrozen_modules=off"])
    return folder


@pytest.fixture(autouse=True)
def inline_matplotlib(monkeypatch):
    # The kernel inherits the environment: a non-interactive MPLBACKEND would make
    # plt.show() warn instead of drawing inline.
    monkeypatch.delenv("MPLBACKEND", raising=False)


def test_tour_is_stored_without_outputs():
    notebook = nbformat.read(TOUR, as_version=4)
    nbformat.validate(notebook)
    code = [cell for cell in notebook.cells if cell.cell_type == "code"]
    assert code
    for cell in code:
        stored = cell.outputs == [] and cell.execution_count is None
        assert stored, f"clear the outputs of every cell before committing: {cell.source[:60]!r}"


def test_tour_runs_without_errors_or_warnings(tmp_path, kernels):
    notebook = quick_tour()
    assert execute(notebook, tmp_path, kernels) == []
    outputs = [output for cell in notebook.cells for output in cell.get("outputs", [])]
    images = [output for output in outputs if "image/png" in output.get("data", {})]
    assert len(images) >= 5  # the figures were drawn inline
    pages = [
        output["data"]["text/html"] for output in outputs if "text/html" in output.get("data", {})
    ]
    assert any("<iframe srcdoc=" in page and "meshcat" in page.lower() for page in pages)


def test_a_broken_cell_or_a_warning_fails(tmp_path, kernels):
    notebook = new_notebook(cells=[new_code_cell("import warnings\nwarnings.warn('careful')")])
    problems = execute(notebook, tmp_path, kernels)
    assert len(problems) == 1 and "UserWarning: careful" in problems[0]
    notebook = new_notebook(cells=[new_code_cell("1 / 0")])
    with pytest.raises(CellExecutionError, match="ZeroDivisionError"):
        execute(notebook, tmp_path, kernels)
