"""Control steps per second of RockEnv.step on one core, against the raw physics bound.

    python examples/benchmark.py       # single-robot speed, then the two ways to use both cores

The bound: the same robot, terrain and sub-steps, with only stepSimulation called (no motor model,
no observation, no reward). Their ratio is what the Python around the physics costs.
"""
import multiprocessing
import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p

import examples
import robot
import rock


def run(steps=3000, terrains=("flat", "rough")) -> dict:
    results = {}
    for terrain in terrains:
        env = rock.RockEnv(terrain=terrain, coast_steps=0)
        obs, _ = env.reset(seed=0)
        controller = robot.ProjectionController()
        start = time.perf_counter()
        for _ in range(steps):
            obs, _, terminated, truncated, _ = env.step(controller(obs))
            if terminated:
                obs, _ = env.reset()
        env_rate = steps / (time.perf_counter() - start)
        start = time.perf_counter()
        for _ in range(steps):
            for _ in range(env.substeps):
                p.stepSimulation(physicsClientId=env.client)
        physics_rate = steps / (time.perf_counter() - start)
        env.close()
        results[terrain] = {
            "env_steps_per_s": round(env_rate),
            "physics_bound_steps_per_s": round(physics_rate),
            "ratio": round(env_rate / physics_rate, 3),
            "substeps": env.substeps,
        }
        print(
            f"{terrain:>5}: RockEnv.step {env_rate:7.0f} steps/s, stepSimulation alone "
            f"{physics_rate:7.0f} "
            f"steps/s ({env.substeps} sub-steps each), ratio {env_rate / physics_rate:.2f}"
        )
    return results



def vector_run(num_envs=16, steps=200, terrain="rough,flat") -> dict:
    """Simulation throughput of the two ways to use both cores: gymnasium's AsyncVectorEnv (one
    process per robot) against parallel.VecRock (two processes, each stepping its half of the
    robots)."""
    import gymnasium
    import parallel
    import train
    terrains = terrain.split(",")
    actions = np.zeros((num_envs, 1), np.float32)
    make = [
        lambda i=i: rock.RockEnv(terrain=terrains[i % len(terrains)], randomize=True)
        for i in range(num_envs)
    ]
    vector = gymnasium.vector.AsyncVectorEnv(make, context="spawn")
    vector.reset(seed=0)
    start = time.perf_counter()
    for _ in range(steps):
        vector.step(actions)
    async_rate = num_envs * steps / (time.perf_counter() - start)
    vector.close()
    config = train.TrainConfig(num_envs=num_envs, terrains=terrain)
    envs = parallel.VecRock(train.robot_specs(config), config.num_workers)
    envs.observations()
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(actions)
    ours = num_envs * steps / (time.perf_counter() - start)
    envs.close()
    print(
        f"{num_envs} robots ({terrain}): AsyncVectorEnv {async_rate:.0f} steps/s, "
        f"VecRock (2 processes) {ours:.0f} steps/s"
    )
    return {"async_vector_env_steps_per_s": round(async_rate), "vec_rock_steps_per_s": round(ours)}


def _spin(stop):
    while not stop.is_set():                               # a CPU-bound process: another user's job
        sum(range(10_000))


def busy_policy_calls(calls=500, busy=2) -> dict:
    """ms per call of the shipped policy on one observation, alone and while `busy` CPU-bound
    processes hold the cores (PolicyController runs the call on one torch thread)."""
    import agent
    policy = agent.load_policy()
    obs = np.zeros(robot.OBS_SIZE, np.float32)
    result = {}
    for label, load in (("idle", 0), (f"{busy} busy processes", busy)):
        stop = multiprocessing.get_context("spawn").Event()
        workers = [
            multiprocessing.get_context("spawn").Process(target=_spin, args=(stop,), daemon=True)
            for _ in range(load)
        ]
        for w in workers:
            w.start()
        time.sleep(1.0 if load else 0.0)
        times = []
        for _ in range(calls):
            start = time.perf_counter()
            policy(obs)
            times.append((time.perf_counter() - start) * 1000)
        stop.set()
        for w in workers:
            w.join()
        result[label] = {"median_ms": round(float(np.median(times)), 3),
                         "p99_ms": round(float(np.percentile(times, 99)), 3)}
        print(f"policy call, {label}: median {result[label]['median_ms']:.3f} ms, "
              f"99th percentile {result[label]['p99_ms']:.3f} ms over {calls} calls")
    return result


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False, outputs=False)
    parser.add_argument("--steps", type=int, default=3000, help="control steps per terrain")
    args = parser.parse_args()
    run(steps=args.steps)
    vector_run()
    busy_policy_calls()
