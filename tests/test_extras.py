"""A student's install: the library without TensorFlow, the deploy and notebooks extras, and
requirements.txt pinning all of them for CI."""
import importlib
import importlib.util
import os
import re
import sys

import pytest

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")


def project() -> dict:
    tomllib = pytest.importorskip("tomllib")                    # Python 3.11 on
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as f:
        return tomllib.load(f)["project"]


def test_the_library_needs_no_tensorflow_and_the_extras_name_their_packages():
    names = lambda requirements: {re.split(r"[<>=; ]", r)[0] for r in requirements}  # noqa: E731
    core, extras = names(project()["dependencies"]), project()["optional-dependencies"]
    assert not core & {"tensorflow", "tensorflow-cpu", "tflite-micro", "jupytext"}
    assert names(extras["deploy"]) == {"tensorflow-cpu", "tflite-micro"}
    assert names(extras["notebooks"]) >= {"jupytext", "nbclient", "ipykernel"}
    pinned = dict(line.split("==") for line in open(os.path.join(ROOT, "requirements.txt"))
                  if "==" in line and not line.startswith("#"))
    assert core | names(extras["deploy"]) | names(extras["notebooks"]) <= set(pinned)


def test_without_the_deploy_extra_import_deploy_names_it(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *args: None if name == "tflite_micro" else real(name, *args))
    monkeypatch.delitem(sys.modules, "deploy", raising=False)       # put back after the test
    with pytest.raises(ImportError, match=r'needs tflite_micro .* pip install -e "\.\[deploy\]"'):
        importlib.import_module("deploy")
