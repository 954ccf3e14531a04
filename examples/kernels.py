"""What replays bit for bit: a tiny training run and PPO's matrix products under three sets of CPU
kernels, in fresh processes.

    python examples/kernels.py          # the weights' digest, first losses and timings of each

"pinned" is what cpu.pin() sets (cpu.AVX2_KERNELS on an x86_64 CPU with AVX2),
"native" lets each library pick its kernels for this CPU (ROCK_KERNELS=native), "second" runs the
kernels of a CPU without AVX2 (cpu.SECOND_KERNELS, as .ci/run's second pass). Equal digests:
the same weights to the bit. The timings are of one PPO minibatch update (512 samples, both threads)
and of one rollout step's policy call (32 robots, one thread); run it on an otherwise idle machine.
"""
import json
import os
import subprocess
import sys
import tempfile

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import cpu
import examples

_CHILD = r'''
import json, sys, tempfile, time
import cpu; cpu.pin()
import torch
import agent, train
with tempfile.TemporaryDirectory() as run_dir:
    config = train.TrainConfig(total_steps=4 * 16 * 4, num_envs=4, steps_per_env=16,
                               num_workers=1, coast=False, run_dir=run_dir)
    result = train.train(config)
    digest = agent.weights_digest(agent.load_policy(result["checkpoint"]).model)
model, obs = agent.ActorCritic(), torch.rand(512, 45)
optimizer = torch.optim.Adam(model.parameters())
def timed(work, repeats):
    work()
    start = time.perf_counter()
    for _ in range(repeats):
        work()
    return (time.perf_counter() - start) / repeats * 1e3
def update():
    mean, value = model(obs)
    optimizer.zero_grad()
    (mean.square().mean() + value.square().mean()).backward()
    optimizer.step()
cpu.set_threads("update")
update_ms = timed(update, 40)
cpu.set_threads("rollout")
with torch.no_grad():
    step_ms = timed(lambda: model(obs[:32]), 300)
print(json.dumps({"kernels": cpu.kernels(), "digest": digest[:16],
                  "first_losses": result["first_losses"], "update_ms": update_ms,
                  "step_ms": step_ms}))
'''
SETS = {"pinned": {}, "native": {"ROCK_KERNELS": "native"}, "second": cpu.SECOND_KERNELS}


def measure(name) -> dict:
    """The tiny run and timings in a fresh process under the kernels of SETS[name]."""
    env = {k: v for k, v in os.environ.items() if k not in cpu.AVX2_KERNELS}
    with tempfile.TemporaryDirectory() as cwd:
        done = subprocess.run([sys.executable, "-c", _CHILD], env={**env, **SETS[name]},
                              cwd=cwd, capture_output=True, text=True, timeout=600,
                              check=False)
    if done.returncode:
        raise RuntimeError(f"the {name} run failed:\n{done.stderr[-2000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def run(names=tuple(SETS)) -> dict:
    """Each set's kernels, digest, value loss and timings; prints a table."""
    results = {name: measure(name) for name in names}
    print("| kernels | ATen | MKL_CBWR | weights digest | value loss | update (ms) | step (ms) |")
    print("|---|---|---|---|---|---|---|")
    for name, r in results.items():
        print(f"| {name} | {r['kernels']['aten']} | {r['kernels']['MKL_CBWR'] or '(unset)'} | "
              f"{r['digest']} | {r['first_losses']['value_loss']:.9f} | {r['update_ms']:.2f} | "
              f"{r['step_ms']:.3f} |")
    return results


if __name__ == "__main__":
    examples.cli(__doc__, seed=False, outputs=False).parse_args()
    run()
