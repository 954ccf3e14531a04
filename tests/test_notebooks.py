"""The course's notebooks: their percent-format sources (examples/notebooks/*.py) converted by
jupytext and executed cell by cell in a real kernel (python3) through nbclient, in a temporary
working directory. A cell that raises fails the test with the cell and its traceback. Notebook 3
runs twice: as installed, and in a kernel where TensorFlow and tflite_micro cannot be imported
(the deploy extra missing), where only its numpy walk-through computes."""
import glob
import importlib
import importlib.util
import os
import subprocess
import sys

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
NOTEBOOKS = sorted(glob.glob(os.path.join(HERE, "..", "examples", "notebooks", "*.py")))
EXTRA = 'the notebooks extra: pip install -e ".[notebooks]"'
PIN = "import cpu; cpu.pin()"
HIDE_DEPLOY = ("import sys\n"
               "sys.modules['tensorflow'] = sys.modules['tflite_micro'] = None  # not installed")
"""Run first in the kernel: `import tensorflow` then raises, find_spec gives None, and deploy.py's
own check refuses to import, as on a machine without the deploy extra."""
NEEDS_DEPLOY = "needs the deploy extra"
FIGURES = {"01_robot_and_controller.py": 4, "02_ppo.py": 3, "03_int8_and_firmware.py": 4,
           "04_speed_and_precision.py": 2}
"""The inline PNG figures each notebook shows."""
FIGURES_WITHOUT_DEPLOY = 2
"""Notebook 3's without the deploy extra: its numpy walk-through's."""
GIFS = {"01_robot_and_controller.py": 3}
"""The animations (inline GIFs) a notebook shows: the lap, a turn and a jump."""
PIP_EDITABLE = [sys.executable, "-m", "pip", "install", "-e"]
RUNS = [pytest.param(path, True, id=os.path.basename(path)) for path in NOTEBOOKS] + [
    pytest.param(path, False, id=os.path.basename(path)[:-3] + "-without-deploy.py")
    for path in NOTEBOOKS if "int8" in os.path.basename(path)]


def first_code_cell(path) -> str:
    notebook = pytest.importorskip("jupytext", reason=EXTRA).read(path)
    return next(cell.source for cell in notebook.cells if cell.cell_type == "code")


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


def test_every_first_cell_installs_if_missing_then_pins_before_numpy_and_torch():
    installs = set()
    for path in NOTEBOOKS:
        source = first_code_cell(path)
        assert source.startswith("ROCK_REPO = None"), path              # the teacher's one line
        install, pin, _ = source.partition("\n" + PIN)
        assert pin, f"{path}: no line starting {PIN!r} in the first cell"
        assert 'find_spec("agent") is None' in install, path
        for module in ("numpy", "torch", "matplotlib", "agent", "rock", "robot"):
            assert f"import {module}" not in install, (path, module)  # nothing loads before pin
        installs.add(install)
    assert len(installs) == 1, "the four notebooks' install lines differ"


@pytest.mark.parametrize("rock_repo, commands, on_path", [
    (None, [PIP_EDITABLE + ["../.."]], "../.."),          # by default: the repository itself
    ("git+https://example.invalid/rock.git",
     [["git", "clone", "--depth", "1", "https://example.invalid/rock.git", "rock"],
      PIP_EDITABLE + ["rock"]], "rock"),
], ids=["folder", "git-url"])
def test_the_install_branch_where_the_library_is_missing(rock_repo, commands, on_path,
                                                         monkeypatch):
    """The first cell's install lines run as they would where `agent` is not importable (pip and
    git recorded, not run), from the folder a notebook runs in: examples/notebooks/."""
    install = first_code_cell(NOTEBOOKS[0]).partition("\n" + PIN)[0]
    calls = []
    monkeypatch.setattr(importlib.util, "find_spec", lambda name: None)
    monkeypatch.setattr(subprocess, "check_call", lambda command: calls.append(command))
    monkeypatch.setattr(sys, "path", list(sys.path))
    monkeypatch.chdir(os.path.dirname(NOTEBOOKS[0]))
    if rock_repo is None:
        monkeypatch.delenv("ROCK_REPO", raising=False)
    else:
        monkeypatch.setenv("ROCK_REPO", rock_repo)
    exec(compile(install, NOTEBOOKS[0], "exec"), {})
    assert calls == commands
    assert sys.path[0] == os.path.abspath(on_path)
    if rock_repo is None:                                  # ../.. from the notebooks: the repo
        with open(os.path.join(on_path, "pyproject.toml")) as f:
            assert 'name = "rock"' in f.read()
        assert os.path.isfile(os.path.join(on_path, "policies", "rock_policy.pt"))


def test_hiding_the_deploy_extra_makes_import_deploy_fail(monkeypatch):
    """What HIDE_DEPLOY does to the kernel, here: the no-deploy run could not import deploy."""
    for name in ("tensorflow", "tflite_micro"):
        monkeypatch.setitem(sys.modules, name, None)
    monkeypatch.delitem(sys.modules, "deploy", raising=False)   # restored afterwards
    assert importlib.util.find_spec("tensorflow") is None
    with pytest.raises(ModuleNotFoundError, match="deploy extra"):
        importlib.import_module("deploy")
    with pytest.raises(ImportError):
        importlib.import_module("tensorflow")


@pytest.mark.slow
@pytest.mark.parametrize("path, with_deploy", RUNS)
def test_notebook_executes_and_shows_its_figures(path, with_deploy, tmp_path):
    jupytext = pytest.importorskip("jupytext", reason=EXTRA)
    nbclient = pytest.importorskip("nbclient", reason=EXTRA)
    nbformat = pytest.importorskip("nbformat", reason=EXTRA)
    pytest.importorskip("ipykernel", reason=EXTRA)
    name = os.path.basename(path)
    int8 = "int8" in name
    if int8 and with_deploy:
        pytest.importorskip("deploy")              # skips with the deploy extra's name
    notebook = jupytext.read(path)
    if not with_deploy:
        notebook.cells.insert(0, nbformat.v4.new_code_cell(HIDE_DEPLOY))
        notebook.cells.append(nbformat.v4.new_code_cell(
            "assert sys.modules['tensorflow'] is None and 'deploy' not in sys.modules"))
    client = nbclient.NotebookClient(notebook, kernel_name="python3", timeout=600,
                                     resources={"metadata": {"path": str(tmp_path)}})
    client.execute()                               # raises CellExecutionError on a failing cell
    outputs = [output for cell in notebook.cells if cell.cell_type == "code"
               for output in cell.outputs]
    figures = sum("image/png" in output.get("data", {}) for output in outputs)
    expected = FIGURES[name] if with_deploy else FIGURES_WITHOUT_DEPLOY
    assert figures >= expected, f"{path}: {figures} inline figures, {expected} expected"
    gifs = sum("image/gif" in output.get("data", {}) for output in outputs)
    assert gifs >= GIFS.get(name, 0), f"{path}: {gifs} animations shown"
    if int8:                                       # each marked cell ran, or said it skipped
        marked = [k for k, cell in enumerate(notebook.cells) if cell.cell_type == "markdown"
                  and NEEDS_DEPLOY in cell.source.lower()]
        assert len(marked) == 4, marked
        for k in marked:
            printed = "".join(output.get("text", "") for output in notebook.cells[k + 1].outputs)
            assert (NEEDS_DEPLOY in printed.lower()) != with_deploy, (k, printed)
    assert os.listdir(tmp_path) == ["runs"] or not os.listdir(tmp_path)    # writes under runs/
