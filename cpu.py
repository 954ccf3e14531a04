"""The machine facts of a run: the CPU kernels it is pinned to, and torch's thread counts.

    import cpu; cpu.pin()          # first, before numpy and torch load (scripts, notebooks, tests)
    python cpu.py -m pytest        # the tests on the kernels of a CPU without AVX2 (SECOND_KERNELS)

Chaotic rollouts replay bit for bit only on the same kernels (last bits vary by instruction set): on
x86_64 with AVX2 or AVX-512, pin() holds them to AVX2 (docs/RESULTS.md, "What replays bit for bit").
"""
import os
import platform
import sys

AVX2_KERNELS = {"MKL_CBWR": "AVX2", "ATEN_CPU_CAPABILITY": "avx2", "ONEDNN_MAX_CPU_ISA": "AVX2",
                "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR"}
SECOND_KERNELS = {"MKL_CBWR": "COMPATIBLE", "ATEN_CPU_CAPABILITY": "default",
                  "ONEDNN_MAX_CPU_ISA": "SSE41", "NPY_DISABLE_CPU_FEATURES": "X86_V3 X86_V4"}
"""The kernels of a CPU without AVX2 (SSE2 to SSE4.2): .ci/run runs the tests on them again."""
THREADS = {"rollout": 1, "update": 2, "one observation": 1}
"""torch's threads: one while the workers step (a second only spins), both cores for an update."""


def has_avx2() -> bool:
    try:
        with open("/proc/cpuinfo") as f:
            return " avx2" in f.read(1 << 16)
    except OSError:
        return False


def pin():
    """Sets unset kernel variables (not if ROCK_KERNELS=native); numpy, torch read them on load."""
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")  # idle OpenMP threads sleep, not spin
    if os.environ.get("ROCK_KERNELS") == "native":
        return
    if platform.machine().lower() not in ("x86_64", "amd64") or not has_avx2():
        return
    unset = [name for name in AVX2_KERNELS if name not in os.environ]
    loaded = [name for name in ("numpy", "torch") if name in sys.modules]
    if unset and loaded:
        raise RuntimeError(f"cpu.pin() after {' and '.join(loaded)} loaded: their kernels are "
                           "chosen already; call it first (a script's first lines, a notebook's "
                           "first cell)")
    for name in unset:
        os.environ[name] = AVX2_KERNELS[name]


def kernels() -> dict:
    """The machine, versions and kernels that decide a run's last bits (kept with its digest)."""
    import numpy
    import torch
    return {"machine": platform.machine(), "torch": str(torch.__version__),
            "numpy": str(numpy.__version__), "aten": str(torch.backends.cpu.get_cpu_capability()),
            **{name: os.environ.get(name, "") for name in AVX2_KERNELS}}


def set_threads(role: str) -> int:
    """Sets torch's thread count for role (a key of THREADS); returns the count it had."""
    import torch
    before = torch.get_num_threads()
    torch.set_num_threads(THREADS[role])
    return before


if __name__ == "__main__":       # python cpu.py ARGS: python ARGS under SECOND_KERNELS
    import subprocess
    sys.exit(subprocess.call([sys.executable, *sys.argv[1:]], env={**os.environ, **SECOND_KERNELS}))
