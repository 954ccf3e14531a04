"""The CPU kernels every module pins before numpy and torch load (configs)."""
import ast
import glob
import os
import subprocess
import sys

import pytest

import configs

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("numpy", "torch", "gymnasium", "pybullet", "matplotlib", "tensorflow")


def test_every_module_imports_configs_before_numpy_or_torch():
    late = []
    for path in glob.glob(os.path.join(ROOT, "**", "*.py"), recursive=True):
        if path.endswith("configs.py") or ".venv" in path or "/runs/" in path:
            continue
        names = []
        for node in ast.parse(open(path).read()).body:                   # top-level imports
            if isinstance(node, ast.Import):
                names += [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names.append(node.module.split(".")[0])
        heavy = [k for k, name in enumerate(names) if name in HEAVY]
        if heavy and ("configs" not in names or names.index("configs") > heavy[0]):
            late.append(os.path.relpath(path, ROOT))
    assert late == [], f"these import numpy or torch before configs: {late}"


def run_python(code, **env):
    clean = {k: v for k, v in os.environ.items()
             if k not in configs.AVX2_KERNELS and k != "ROCK_KERNELS"}
    done = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, cwd=ROOT,
                          capture_output=True, text=True, timeout=120, check=True)
    return done.stdout.strip()


@pytest.mark.slow  # three fresh interpreters, each importing torch
def test_the_pin_applies_on_an_avx2_cpu_and_gives_way_to_what_is_set():
    code = "import configs, os; print(os.environ.get('MKL_CBWR'), configs.kernels()['aten'])"
    if configs._has_avx2():
        assert run_python(code) == "AVX2 AVX2"
    assert run_python(code, MKL_CBWR="COMPATIBLE", ATEN_CPU_CAPABILITY="default") == \
        "COMPATIBLE DEFAULT"
    assert run_python(code, ROCK_KERNELS="native").split()[0] == "None"


def test_the_thread_counts_are_set_by_role_and_the_old_count_returned():
    import torch
    before = torch.get_num_threads()
    assert configs.set_threads("rollout") == before and torch.get_num_threads() == 1
    assert configs.set_threads("update") == 1 and torch.get_num_threads() == 2
    torch.set_num_threads(before)
