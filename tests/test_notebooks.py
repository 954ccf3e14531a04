"""The course's notebooks: their percent-format sources (examples/notebooks/*.py) converted by
jupytext and executed cell by cell in a real kernel (python3) through nbclient, in a temporary
working directory. A cell that raises fails the test with the cell and its traceback."""
import glob
import os

import pytest

NOTEBOOKS = sorted(glob.glob(os.path.join(os.path.dirname(__file__), "..", "examples", "notebooks",
                                          "*.py")))
EXTRA = 'the notebooks extra: pip install -e ".[notebooks]"'


def test_every_notebook_converts_with_its_cells_in_order():
    jupytext = pytest.importorskip("jupytext", reason=EXTRA)
    assert len(NOTEBOOKS) == 4
    for path in NOTEBOOKS:
        notebook = jupytext.read(path)
        assert notebook.metadata["kernelspec"]["name"] == "python3", path
        kinds = [cell.cell_type for cell in notebook.cells]
        assert kinds[0] == "markdown" and kinds.count("code") >= 4, (path, kinds)
        for cell in notebook.cells:
            if cell.cell_type == "code":
                compile(cell.source, path, "exec")           # plain Python, no magics
        assert any("load_policy()" in cell.source for cell in notebook.cells), path


@pytest.mark.slow
@pytest.mark.parametrize("path", NOTEBOOKS, ids=os.path.basename)
def test_notebook_executes_and_shows_its_figures(path, tmp_path):
    jupytext = pytest.importorskip("jupytext", reason=EXTRA)
    nbclient = pytest.importorskip("nbclient", reason=EXTRA)
    pytest.importorskip("ipykernel", reason=EXTRA)
    if "int8" in os.path.basename(path):
        pytest.importorskip("deploy")              # skips with the deploy extra's name
    notebook = jupytext.read(path)
    client = nbclient.NotebookClient(notebook, kernel_name="python3", timeout=600,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()                               # raises CellExecutionError on a failing cell
    outputs = [output for cell in notebook.cells if cell.cell_type == "code"
               for output in cell.outputs]
    figures = sum("image/png" in output.get("data", {}) for output in outputs)
    assert figures >= 2, f"{path}: {figures} inline figures"
    assert os.listdir(tmp_path) == ["runs"] or not os.listdir(tmp_path)    # writes under runs/
