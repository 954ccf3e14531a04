"""A run's settings: dataclass configs on the command line (one --flag per field, its docstring as
the help), the CPU kernels that make a run replay, and torch's thread counts.

    python train.py --help                     # TrainConfig's fields, with their docstrings
    python configs.py -m pytest                # the tests on a CPU without AVX2 (SECOND_KERNELS)

The docstring under each field (the CleanRL and nanoGPT way of documenting a setting) is read from
the source, so the help and the code cannot drift apart.
"""
from dataclasses import fields
import argparse
import ast
import inspect
import os
import platform

# Which CPU kernels torch and numpy run, fixed before either is imported: every module of the
# library imports configs before numpy or torch. A kernel's last bits depend on the instruction set
# it was compiled for, and a chaotic rollout amplifies them, so a run replays bit for bit only on
# machines that run the same kernels. On an x86_64 CPU with AVX2, each library is held to its AVX2
# kernels (an AVX-512 machine then computes what an AVX2 one does): MKL's matrix products
# (MKL_CBWR), ATen's vector kernels (ATEN_CPU_CAPABILITY), oneDNN's (ONEDNN_MAX_CPU_ISA) and numpy's
# dispatch (NPY_DISABLE_CPU_FEATURES). A variable already set is left alone (.ci/run sets others to
# run the tests on a second instruction set). Idle OpenMP threads sleep instead of spinning: a PPO
# update took 1.24 s alone and 2.60 s beside two busy processes spinning, 0.32 and 1.02 s sleeping.
AVX2_KERNELS = {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
                "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
SECOND_KERNELS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "default",
                  "ONEDNN_MAX_CPU_ISA": "SSE41", "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4"}
"""The kernels of a CPU without AVX2 (SSE2 to SSE4.2): .ci/run runs the tests on them again."""


def _has_avx2() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx2" in f.read(1 << 16)
    except OSError:
        return False


os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
NATIVE = os.environ.get("ROCK_KERNELS") == "native"
"""ROCK_KERNELS=native leaves every library to pick its own kernels (examples/kernels.py measures
what the pin costs and changes)."""
if not NATIVE and platform.machine().lower() in ("x86_64", "amd64") and _has_avx2():
    for _name, _value in AVX2_KERNELS.items():
        os.environ.setdefault(_name, _value)


def kernels() -> dict:
    """What decides the last bits of a run's numbers here: the machine, the torch and numpy
    versions and the instruction sets their kernels run (recorded with a run's digest)."""
    import numpy
    import torch
    return {"machine": platform.machine(), "torch": str(torch.__version__),
            "numpy": str(numpy.__version__), "aten": str(torch.backends.cpu.get_cpu_capability()),
            **{name: os.environ.get(name, "") for name in AVX2_KERNELS}}


THREADS = {"rollout": 1, "update": 2, "one observation": 1}
"""torch's intra-op threads by what runs: while the simulation workers step (small batches: a
second thread only spins against them, a single policy call took 0.5 ms alone and 2-48 ms beside
busy simulations), for an update (the workers wait: both cores), for one observation."""


def set_threads(role: str) -> int:
    """Sets torch's thread count for role (a key of THREADS); returns the count it had."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(THREADS[role])
    return before


def field_docs(cls) -> dict:
    """The docstring under each field of a dataclass (they become --help)."""
    tree = ast.parse(inspect.getsource(cls).lstrip())
    body, docs = tree.body[0].body, {}
    for node, following in zip(body, body[1:]):
        if isinstance(node, ast.AnnAssign) and isinstance(following, ast.Expr) \
                and isinstance(following.value, ast.Constant):
            docs[node.target.id] = " ".join(following.value.value.split())
    return docs


def add_config_flags(parser, cls):
    """One --flag per dataclass field, with its docstring and default as help."""
    docs = field_docs(cls)
    for f in fields(cls):
        flag = "--" + f.name.replace("_", "-")
        text = f"{docs.get(f.name, '')} (default: {f.default})"
        if f.type in (bool, "bool"):
            parser.add_argument(flag, action=argparse.BooleanOptionalAction,
                                default=argparse.SUPPRESS, help=text)
        else:
            parser.add_argument(flag, type=type(f.default), default=argparse.SUPPRESS, help=text)


if __name__ == "__main__":       # python configs.py ARGS: python ARGS under SECOND_KERNELS
    import subprocess
    import sys
    sys.exit(subprocess.call([sys.executable, *sys.argv[1:]], env={**os.environ,
                                                                  **SECOND_KERNELS}))
