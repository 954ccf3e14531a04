"""Where a training iteration's time goes, against the physical limit of the simulator.

    python examples/benchmark.py                   # train.py's defaults: one iteration's parts
    python examples/benchmark.py --vector          # also AsyncVectorEnv against parallel.VecRock

One iteration of train.py at its defaults (32 robots, half rough, half flat, 64 steps each) is
timed as train() runs it: the rollout through parallel.VecRock (this process steps the first
share of the robots, a worker process the other), GAE and the update. The rollout is
then taken apart on the same robots: the same steps are recorded in this process (the policy's
forward passes timed, each action and each motor torque kept), then replayed in as many
processes as the workers, split as they split the robots and started together: RockEnv.step with
the recorded actions (the robots' whole step, no pipes), and the physics alone, the recorded
torques through stepSimulation (the moving robot's contacts, not a resting one's). The rollout's
wall time less those is the pipes and the waiting. The physical limit is the physics replay in as
many processes as there are cores: the rollout's throughput as a fraction of it is what the
Python around the physics, the pipes and the policy cost. Last, the update's arithmetic rate
against a large matrix product's, and the floor of a whole run: its iterations at the physical
limit plus GAE and the update, with no Python, pipes or forward passes. Run it on an otherwise
idle machine.
"""
import math
import multiprocessing
import os
import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import pybullet as p
import torch

import agent
import cpu
import examples
import parallel
import robot
import rock
import train


def record_rollout(config: train.TrainConfig, model, steps) -> dict:
    """config's robots stepped in this process by model's stochastic policy for steps: the time in
    the policy's forward passes, and each robot's actions and motor torques (what the replays
    apply)."""
    specs = train.robot_specs(config)
    envs = [rock.RockEnv(**task) for task, _ in specs]
    torques, actions = [[] for _ in envs], np.zeros((steps, len(envs), 1), np.float32)
    for env, log in zip(envs, torques):
        drive = env.drive                    # the one actuator, wrapped to record its torques

        def recorded(torque_at, substeps, drive=drive, log=log):
            drive(lambda w: log.append(torque_at(w)) or log[-1], substeps)
        env.drive = recorded
    obs = np.stack([env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, specs)])
    policy_s = 0.0
    cpu.set_threads("rollout")
    with torch.no_grad():
        for t in range(steps):
            start = time.perf_counter()
            mean, _ = model(torch.as_tensor(obs))
            actions[t] = (mean + model.log_std.exp() * torch.randn_like(mean)).numpy()
            policy_s += time.perf_counter() - start
            for i, env in enumerate(envs):
                obs[i], _, terminated, truncated, _ = env.step(actions[t, i])
                if terminated or truncated:
                    obs[i] = env.reset()[0]
    for env in envs:
        env.close()
    return {"policy_s": policy_s, "actions": actions, "torques": torques}


def replay(job) -> float:
    """Seconds to replay a share of the robots from their first reset, every process starting at
    job's start time: with actions (steps, n, 1), RockEnv.step; with torques, the physics alone
    (setJointMotorControl2 and stepSimulation at each physics step, nothing else)."""
    start_at, specs, actions, torques = job
    envs = [rock.RockEnv(**task) for task, _ in specs]
    for env, (_, seed) in zip(envs, specs):
        env.reset(seed=seed)
    while time.time() < start_at:        # every process starts together: a wall time
        time.sleep(0.001)
    start = time.perf_counter()
    if actions is not None:
        for row in actions:
            for env, action in zip(envs, row):
                if env.step(action)[2:4] != (False, False):
                    env.reset()
    else:
        for env, log in zip(envs, torques):
            cid, body = env.client, env.robot
            for torque in log:
                p.setJointMotorControl2(body, 0, p.TORQUE_CONTROL, force=torque,
                                        physicsClientId=cid)
                p.stepSimulation(physicsClientId=cid)
    elapsed = time.perf_counter() - start
    for env in envs:
        env.close()
    return elapsed


def in_processes(specs, processes, actions=None, torques=None) -> float:
    """The slowest share's replay seconds, the robots split over processes as VecRock does."""
    shares = np.array_split(np.arange(len(specs)), processes)
    start_at = time.time() + 1.5 + 0.05 * len(specs)   # after every process has built its robots
    jobs = [(start_at, [specs[i] for i in share],
             None if actions is None else actions[:, share],
             None if torques is None else [torques[i] for i in share]) for share in shares]
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        return max(pool.map(replay, jobs))


def iteration(config: train.TrainConfig, model, repeats) -> dict:
    """Iterations as train() runs them (after a first, warming one): the median seconds of the
    rollout, GAE and the update over repeats."""
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    envs = parallel.VecRock(train.robot_specs(config), config.num_workers)
    times = {"rollout_s": [], "gae_s": [], "update_s": []}
    try:
        obs = envs.observations()
        for k in range(repeats + 1):
            start = time.perf_counter()
            buf, obs, _ = train.collect_rollout(model, envs, obs, config.steps_per_env)
            rollout_s = time.perf_counter() - start
            start = time.perf_counter()
            train.compute_gae(buf["rewards"], buf["values"], buf["next_values"],
                              buf["terminated"], buf["truncated"], config.gamma, config.gae_lambda)
            gae_s = time.perf_counter() - start
            start = time.perf_counter()
            train.update(model, optimizer, buf, config, train.Extension(), k, repeats + 1,
                         config.learning_rate)
            for name, seconds in (("rollout_s", rollout_s), ("gae_s", gae_s),
                                  ("update_s", time.perf_counter() - start)):
                times[name] += [seconds] if k else []
    finally:
        envs.close()
    return {name: float(np.median(values)) for name, values in times.items()}


def matmul_flops_per_s(n=1024, repeats=10) -> float:
    """This machine's float32 rate on a large matrix product, at the update's torch threads."""
    before = cpu.set_threads("update")
    a, b = torch.randn(n, n), torch.randn(n, n)
    torch.mm(a, b)
    start = time.perf_counter()
    for _ in range(repeats):
        torch.mm(a, b)
    seconds = time.perf_counter() - start
    torch.set_num_threads(before)
    return 2 * n ** 3 * repeats / seconds


def update_flops(config: train.TrainConfig, model) -> float:
    """The update's arithmetic: about 6 flops per weight per sample (2 forward, 4 backward), every
    sample of the batch through actor and critic once an epoch."""
    weights = sum(m.weight.numel() for m in model.modules() if isinstance(m, torch.nn.Linear))
    return 6.0 * weights * config.num_envs * config.steps_per_env * config.epochs


def run(config: train.TrainConfig | None = None, processes=None, repeats=5) -> dict:
    """The parts of one iteration of config (train.py's defaults), in seconds (medians of repeats:
    the rollout's parts from repeats x steps_per_env recorded steps, each replay timed 3 times),
    and the fraction of the physical limit its rollout reaches; printed as a table."""
    config = config or train.TrainConfig()
    processes = processes or os.cpu_count()
    agent.seed_all(config.seed)
    model = agent.ActorCritic(hidden=agent.hidden_sizes(config.hidden), init_std=config.init_std,
                              activation=config.activation)
    parts = iteration(config, model, repeats)
    recorded = record_rollout(config, model, repeats * config.steps_per_env)
    specs, workers = train.robot_specs(config), config.num_workers

    def timed(count, **replayed):      # per iteration: the median of 3 replays, over repeats
        return float(np.median([in_processes(specs, count, **replayed) for _ in range(3)])) \
            / repeats
    env_s, physics_s = timed(workers, actions=recorded["actions"]), timed(
        workers, torques=recorded["torques"])
    limit_s = physics_s if processes == workers else timed(processes, torques=recorded["torques"])
    rollout = {"physics (stepSimulation, the workers in parallel)": physics_s,
               "the env's Python (RockEnv.step less physics)": env_s - physics_s,
               "the policy's forward passes": recorded["policy_s"] / repeats}
    rollout["the pipes and waiting (the rest)"] = parts["rollout_s"] - sum(rollout.values())
    total = parts["rollout_s"] + parts["gae_s"] + parts["update_s"]
    batch = config.num_envs * config.steps_per_env
    throughput, limit = batch / parts["rollout_s"], batch / limit_s
    result = {"rollout_s": parts["rollout_s"], "rollout_parts_s": rollout,
              "gae_s": parts["gae_s"], "update_s": parts["update_s"],
              "iteration_s": total, "rollout_steps_per_s": throughput,
              "limit_steps_per_s": limit, "fraction_of_limit": throughput / limit,
              "update_share": (parts["gae_s"] + parts["update_s"]) / total, "processes": processes}
    print(f"one iteration of train.py's defaults ({config.num_envs} robots x "
          f"{config.steps_per_env} steps, {config.terrains}, {workers} workers): "
          f"{total:.2f} s\n| part | s | share of the iteration |\n|---|---|---|")
    rows = [("rollout", parts["rollout_s"])] + [(f"  {k}", v) for k, v in rollout.items()] + [
        ("GAE", result["gae_s"]), ("update (epochs x minibatches)", result["update_s"])]
    for name, seconds in rows:
        print(f"| {name} | {seconds:.3f} | {seconds / total:.2f} |")
    print(f"rollout {throughput:.0f} steps/s; physical limit (the physics replay in {processes} "
          f"processes) {limit:.0f} steps/s: fraction {result['fraction_of_limit']:.2f}; the "
          f"update's share of the iteration {result['update_share']:.2f}")
    result["update_flops_per_s"] = update_flops(config, model) / parts["update_s"]
    result["matmul_flops_per_s"] = matmul_flops_per_s()
    iterations = math.ceil(config.total_steps / batch)
    result["floor_s"] = iterations * (limit_s + parts["gae_s"] + parts["update_s"])
    print(f"the update: {result['update_flops_per_s'] / 1e9:.0f} Gflop/s, a large matrix "
          f"product here {result['matmul_flops_per_s'] / 1e9:.0f}; the physical limit and the "
          f"update alone, {iterations} iterations: {result['floor_s'] / 60:.1f} min")
    return result


def vector_run(num_envs=16, steps=200, terrain="rough,flat") -> dict:
    """Simulation throughput of the two ways to use both cores: gymnasium's AsyncVectorEnv (one
    process per robot) against parallel.VecRock (this process and one worker, each stepping its
    half)."""
    import gymnasium
    terrains = terrain.split(",")
    actions = np.zeros((num_envs, 1), np.float32)
    make = [lambda i=i: rock.RockEnv(terrain=terrains[i % len(terrains)], randomize=True)
            for i in range(num_envs)]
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
    print(f"{num_envs} robots ({terrain}): AsyncVectorEnv {async_rate:.0f} steps/s, "
          f"VecRock (2 processes) {ours:.0f} steps/s")
    return {"async_vector_env_steps_per_s": round(async_rate), "vec_rock_steps_per_s": round(ours)}


if __name__ == "__main__":
    parser = examples.cli(__doc__, seed=False, outputs=False)
    parser.add_argument("--vector", action="store_true",
                        help="also time AsyncVectorEnv against parallel.VecRock")
    args = parser.parse_args()
    run()
    if args.vector:
        vector_run()
