"""Where a training iteration's time goes, against the physical limit of the simulator.

    python examples/benchmark.py                   # train.py's defaults: one iteration's parts
    python examples/benchmark.py --vector          # also AsyncVectorEnv against parallel.VecRock

One iteration of train.py at its defaults (32 robots, half rough, half flat, 64 steps each) is
timed as train() runs it: the rollout through parallel.VecRock, GAE and the update. The rollout is
then taken apart on the same robots in this process: the policy's forward passes, RockEnv.step,
and inside it the physics alone, found by replaying the rollout's own motor torques through
stepSimulation (the moving robot's contacts, not a resting one's); what the workers' share of
those leaves of the rollout's wall time is the pipes and the waiting. The physical limit is that
replay in as many processes as there are cores: the rollout's throughput as a fraction of it is
what the Python around the physics, the pipes and the policy cost. Run it on an otherwise idle
machine; the figures are wall times.
"""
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
    the policy's forward passes and in RockEnv.step, and each robot's motor torque at every physics
    step (what the replay applies)."""
    specs = train.robot_specs(config)
    envs = [rock.RockEnv(**task) for task, _ in specs]
    torques = [[] for _ in envs]
    for env, log in zip(envs, torques):
        drive = env.drive                    # the one actuator, wrapped to record its torques

        def recorded(torque_at, substeps, drive=drive, log=log):
            drive(lambda w: log.append(torque_at(w)) or log[-1], substeps)
        env.drive = recorded
    obs = np.stack([env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, specs)])
    policy_s = env_s = 0.0
    cpu.set_threads("rollout")
    with torch.no_grad():
        for _ in range(steps):
            start = time.perf_counter()
            mean, _ = model(torch.as_tensor(obs))
            action = (mean + model.log_std.exp() * torch.randn_like(mean)).numpy()
            policy_s += time.perf_counter() - start
            start = time.perf_counter()
            for i, env in enumerate(envs):
                obs[i], _, terminated, truncated, _ = env.step(action[i])
                if terminated or truncated:
                    obs[i] = env.reset()[0]
            env_s += time.perf_counter() - start
    for env in envs:
        env.close()
    return {"policy_s": policy_s, "env_s": env_s, "torques": torques}


def replay(specs, torques) -> float:
    """Seconds of the physics alone: each robot reset as it was, then its recorded torques applied
    one physics step at a time (setJointMotorControl2 and stepSimulation, nothing else)."""
    envs = [rock.RockEnv(**task) for task, _ in specs]
    for env, (_, seed) in zip(envs, specs):
        env.reset(seed=seed)
    start = time.perf_counter()
    for env, log in zip(envs, torques):
        cid, body = env.client, env.robot
        for torque in log:
            p.setJointMotorControl2(body, 0, p.TORQUE_CONTROL, force=torque, physicsClientId=cid)
            p.stepSimulation(physicsClientId=cid)
    elapsed = time.perf_counter() - start
    for env in envs:
        env.close()
    return elapsed


def _replay_share(args):
    start_at, specs, torques = args
    while time.time() < start_at:        # every process starts together: a wall-time limit
        time.sleep(0.001)
    return replay(specs, torques)


def physical_limit(specs, torques, processes) -> float:
    """Robot steps per second of the replay split over processes, as the workers split the robots:
    the most any rollout of these robots can reach on this machine."""
    shares = np.array_split(np.arange(len(specs)), processes)
    start_at = time.time() + 2.0         # after every process has built its robots
    jobs = [(start_at, [specs[i] for i in share], [torques[i] for i in share])
            for share in shares]
    with multiprocessing.get_context("spawn").Pool(processes) as pool:
        slowest = max(pool.map(_replay_share, jobs))
    steps = sum(len(log) for log in torques) / robot.RockParams().substeps()   # control steps
    return steps / slowest


def iteration(config: train.TrainConfig, model) -> dict:
    """One iteration as train() runs it (after a first, warming one): rollout, GAE, update."""
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    envs = parallel.VecRock(train.robot_specs(config), config.num_workers)
    try:
        obs = envs.observations()
        for _ in range(2):
            start = time.perf_counter()
            buf, obs, _ = train.collect_rollout(model, envs, obs, config.steps_per_env)
            rollout_s = time.perf_counter() - start
            start = time.perf_counter()
            train.update(model, optimizer, buf, config, train.Extension(), 0, 10,
                         config.learning_rate)
            update_s = time.perf_counter() - start
    finally:
        envs.close()
    start = time.perf_counter()
    train.compute_gae(buf["rewards"], buf["values"], buf["next_values"], buf["terminated"],
                      buf["truncated"], config.gamma, config.gae_lambda)
    return {"rollout_s": rollout_s, "gae_s": time.perf_counter() - start,
            "update_s": update_s}


def run(config: train.TrainConfig | None = None, processes=None) -> dict:
    """The parts of one iteration of config (train.py's defaults), in seconds, and the fraction of
    the physical limit its rollout reaches; printed as a table."""
    config = config or train.TrainConfig()
    processes = processes or os.cpu_count()
    agent.seed_all(config.seed)
    model = agent.ActorCritic(hidden=agent.hidden_sizes(config.hidden), init_std=config.init_std,
                              activation=config.activation)
    parts = iteration(config, model)
    recorded = record_rollout(config, model, config.steps_per_env)
    specs = train.robot_specs(config)
    physics_s = replay(specs, recorded["torques"])
    limit = physical_limit(specs, recorded["torques"], processes)
    workers, batch = config.num_workers, config.num_envs * config.steps_per_env
    rollout = {"physics (stepSimulation, per worker)": physics_s / workers,
               "the env's Python (RockEnv.step less physics, per worker)":
                   (recorded["env_s"] - physics_s) / workers,
               "the policy's forward passes": recorded["policy_s"]}
    rollout["the pipes and waiting (the rest)"] = parts["rollout_s"] - sum(rollout.values())
    total = parts["rollout_s"] + parts["update_s"]
    throughput = batch / parts["rollout_s"]
    result = {"rollout_s": parts["rollout_s"], "rollout_parts_s": rollout,
              "gae_s": parts["gae_s"], "update_s": parts["update_s"] - parts["gae_s"],
              "iteration_s": total, "rollout_steps_per_s": throughput,
              "limit_steps_per_s": limit, "fraction_of_limit": throughput / limit,
              "update_share": parts["update_s"] / total, "processes": processes}
    print(f"one iteration of train.py's defaults ({config.num_envs} robots x "
          f"{config.steps_per_env} steps, {config.terrains}, {workers} workers): "
          f"{total:.2f} s\n| part | s | share of the iteration |\n|---|---|---|")
    rows = [("rollout", parts["rollout_s"])] + [(f"  {k}", v) for k, v in rollout.items()] + [
        ("GAE", result["gae_s"]), ("update (epochs x minibatches)", result["update_s"])]
    for name, seconds in rows:
        print(f"| {name} | {seconds:.3f} | {seconds / total:.2f} |")
    print(f"rollout {throughput:.0f} steps/s; physical limit (the replay in {processes} "
          f"processes) {limit:.0f} steps/s: fraction {result['fraction_of_limit']:.2f}; the "
          f"update's share of the iteration {result['update_share']:.2f}")
    return result


def vector_run(num_envs=16, steps=200, terrain="rough,flat") -> dict:
    """Simulation throughput of the two ways to use both cores: gymnasium's AsyncVectorEnv (one
    process per robot) against parallel.VecRock (two processes, each stepping its half)."""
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
