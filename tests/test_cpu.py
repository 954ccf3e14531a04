"""The CPU kernels a run is pinned to where it starts (cpu.pin), and torch's thread counts."""
import ast
import glob
import os
import subprocess
import sys

import pytest

import cpu

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
HEAVY = ("numpy", "torch", "gymnasium", "pybullet", "matplotlib", "tensorflow")
LIBRARY = ("shell", "robot", "rock", "agent", "parallel", "train", "recipe", "deploy")


def top_level_imports(path) -> list:
    names = []
    for node in ast.parse(open(path).read()).body:
        if isinstance(node, ast.Import):
            names += [alias.name.split(".")[0] for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module:
            names.append(node.module.split(".")[0])
        elif isinstance(node, ast.If) and "cpu.pin" in ast.unparse(node):
            names.append("cpu.pin")                      # the run-starts-here block
    return names


def test_every_script_pins_before_numpy_or_torch_and_no_module_pins_on_import():
    late, pinning = [], []
    scripts = glob.glob(os.path.join(ROOT, "examples", "*.py")) + [
        os.path.join(ROOT, f"{name}.py") for name in ("train", "recipe", "deploy")]
    for path in scripts:
        source = open(path).read()
        if 'if __name__ == "__main__"' not in source:
            continue
        names = top_level_imports(path)
        heavy = [k for k, name in enumerate(names) if name in HEAVY + LIBRARY + ("examples",)]
        if heavy and ("cpu.pin" not in names or names.index("cpu.pin") > heavy[0]):
            late.append(os.path.relpath(path, ROOT))
    for name in LIBRARY:
        source = open(os.path.join(ROOT, f"{name}.py")).read()
        for node in ast.parse(source).body:              # a bare top-level cpu.pin() call
            if isinstance(node, ast.Expr) and "cpu.pin" in ast.unparse(node):
                pinning.append(name)
    assert late == [], f"these scripts load numpy, torch or the library before cpu.pin(): {late}"
    assert pinning == [], f"these modules pin on import: {pinning}"


def run_python(code, **env):
    clean = {k: v for k, v in os.environ.items()
             if k not in cpu.AVX2_KERNELS and k != "ROCK_KERNELS"}
    done = subprocess.run([sys.executable, "-c", code], env={**clean, **env}, cwd=ROOT,
                          capture_output=True, text=True, timeout=120)
    return done.returncode, done.stdout.strip(), done.stderr


@pytest.mark.slow  # fresh interpreters, each importing torch
def test_the_pin_applies_on_an_avx2_cpu_gives_way_to_what_is_set_and_refuses_to_come_late():
    code = ("import cpu; cpu.pin(); import os; "
            "print(os.environ.get('MKL_CBWR'), cpu.kernels()['aten'])")
    if cpu.has_avx2():
        assert run_python(code)[1] == "AVX2 AVX2"
        returncode, _, stderr = run_python("import numpy, cpu; cpu.pin()")
        assert returncode != 0 and "cpu.pin() after numpy loaded" in stderr
    assert run_python(code, MKL_CBWR="COMPATIBLE", ATEN_CPU_CAPABILITY="default")[1] == \
        "COMPATIBLE DEFAULT"
    assert run_python(code, ROCK_KERNELS="native")[1].split()[0] == "None"
    # without the pin everything runs, on the library's own choice of kernels
    assert run_python("import os, rock; print(os.environ.get('MKL_CBWR'))")[1] == "None"


def test_the_thread_counts_are_set_by_role_and_the_old_count_returned():
    import torch
    before = torch.get_num_threads()
    assert cpu.set_threads("rollout") == before and torch.get_num_threads() == 1
    assert cpu.set_threads("update") == 1 and torch.get_num_threads() == 2
    torch.set_num_threads(before)
