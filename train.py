"""PPO from scratch in plain PyTorch, training the paper's [512, 256, 128] policy for RockEnv.

    python train.py --total-steps 3000000 --run-dir runs/rough      # resumable: add --resume runs/rough/checkpoint.pt

Lifecycle of one iteration (after rsl_rl): act in num_envs robots for steps_per_env steps, store, compute GAE
returns, then epochs x minibatches of clipped-surrogate updates with the learning rate adapted to a KL target.
Simulation runs in num_workers processes, each stepping its share of the robots in turn (see README: this
is faster here than one process per robot).
"""
from dataclasses import asdict, dataclass, fields
import argparse
import csv
import math
import multiprocessing as mp
import os
import random
import signal
import time

import numpy as np
import torch
import torch.nn as nn

import rock

SHIPPED_POLICY = os.path.join(os.path.dirname(os.path.abspath(__file__)), "policies", "rock_policy.pt")


@dataclass
class TrainConfig:
    total_steps: int = 3_000_000
    """Environment steps in all (the authors: 52-180 million on a GPU; 1-5 million is the range for 2 cores)."""
    num_envs: int = 32
    """Robots simulated in parallel; 16-64. More gives steadier gradients per iteration, fewer updates per step."""
    num_workers: int = 2
    """Simulation processes; one per free core."""
    steps_per_env: int = 64
    """Rollout length per robot per iteration (authors: 64); 32-128."""
    terrains: str = "rough,flat"
    """Comma-separated terrains, given to the robots in turn; rough teaches robustness, flat is 5x cheaper."""
    command_modes: str = "direction"
    """Comma-separated rock.TaskConfig command modes, given to the robots in turn like terrains: "direction" (the
    authors': random directions) and "waypoints" (heading for random points, as the rectangle's operator does)."""
    coast: bool = True
    """Force the action to 0 for 100 of every 400 steps, as the authors trained (restarts from coasting); with
    --no-coast every sample's action matters, which helps a short run on 2 cores."""
    randomize: bool = True
    """Domain randomisation (friction, masses, centres of mass, velocity-loop gain) in every robot."""
    reward: str = ""
    """Reward weights to change, "name=value,..." over rock.TaskConfig's (the authors'); "" keeps them all."""
    learning_rate: float = 1e-3
    """Initial Adam step size; 1e-4..3e-3. The KL rule below adapts it."""
    desired_kl: float = 0.01
    """KL target per minibatch for the adaptive learning rate (authors: 0.01); 0.005-0.02. 0 keeps it fixed."""
    gamma: float = 0.995
    """Discount per 12 ms step: 0.995 looks about 2.4 s ahead; 0.99-0.998."""
    gae_lambda: float = 0.9
    """GAE lambda (authors: 0.9); 0.9-0.97 trades bias for variance."""
    clip: float = 0.2
    """PPO ratio clip and value clip; 0.1-0.3."""
    epochs: int = 5
    """Passes over each rollout; 3-10."""
    minibatches: int = 4
    """Minibatches per pass; 2-8."""
    value_coef: float = 1.0
    """Weight of the value loss; 0.5-1."""
    entropy_coef: float = 0.01
    """Entropy bonus; 0-0.01. Too high keeps the policy noisy."""
    max_grad_norm: float = 1.0
    """Gradient-norm clip; 0.5-1."""
    init_std: float = 1.0
    """Initial action standard deviation (actions are in [-1, 1]); 0.5-1."""
    warm_start_steps: int = 0
    """Behaviour-cloning warm start: env steps driven by the projection teacher (teacher_ramp_rad, plus action
    noise), whose clean actions the actor imitates before PPO starts; 0 is PPO from scratch (the authors'). 50k-300k."""
    warm_start_noise: float = 0.3
    """Std of the noise added to the demonstrated actions while collecting, so the data covers recoveries."""
    imitation_coef: float = 0.0
    """Weight of an imitation term that keeps the actor's mean near the projection controller's action on the
    rollout's own states (behaviour-regularised PPO, as DAPG does with demonstrations); 0 is plain PPO. Steering
    pays off seconds after the action, so its credit is weak in a short run and plain PPO erodes it; 0.3-3 keeps
    it while PPO still moves the policy where its advantages are clear."""
    imitation_end: float = 1.0
    """The imitation weight falls linearly from imitation_coef at the first PPO iteration to imitation_coef times
    this at the last (train.imitation_weight); 1 keeps it; 0.1-0.5 holds the cloned steering early and lets PPO
    buy speed later."""
    imitation_rough: float = 1.0
    """The imitation weight on rough-ground robots as a fraction of the flat ones': the projection controller
    steers well on flat ground (the rectangle) and is slow on rough ground, where plain PPO doubled its speed;
    0.1-0.5 keeps the teacher where it is good. 1 treats both alike."""
    teacher_ramp_rad: float = 0.5
    """The warm start's and imitation term's teacher is the projection controller with its jump from +1 to -1 at
    an angle error of +-pi made a ramp this wide (train.projection_actions); 0 keeps the jump. A network that
    imitates the jump grows a slope so steep that the int8 input step alone moves its action by 0.09 (measured,
    README); 0.5 rad (slope 2 per rad) keeps that at 0.013."""
    critic_warmup_iterations: int = 0
    """First PPO iterations that train only the critic, so the imitated actor is not moved by the advantages
    of a value function that has not learnt yet; 0 (off) or 10-50 after a warm start."""
    hidden: str = "512,256,128"
    """Hidden layer sizes of actor and critic (the paper's)."""
    activation: str = "relu"
    """relu (int8 friendly, the authors') or elu or tanh."""
    seed: int = 0
    """Seeds torch, numpy, random and the robots (robot i gets seed + 1000 i)."""
    run_dir: str = "runs/default"
    """Where the checkpoint, CSV log and learning curve go."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (also written at the end and on Ctrl-C)."""
    resume: str = ""
    """A checkpoint to continue from."""

    def __post_init__(self):
        ranges = {"total_steps": (1, 1e9), "num_envs": (1, 4096), "num_workers": (1, self.num_envs),
                  "steps_per_env": (1, 4096), "learning_rate": (1e-7, 1.0), "gamma": (0.0, 1.0),
                  "gae_lambda": (0.0, 1.0), "clip": (0.01, 1.0), "epochs": (1, 100), "minibatches": (1, 4096),
                  "init_std": (1e-3, 10.0), "warm_start_steps": (0, 1e9), "imitation_coef": (0.0, 100.0),
                  "imitation_end": (0.0, 1.0), "imitation_rough": (0.0, 1.0), "teacher_ramp_rad": (0.0, math.pi),
                  "critic_warmup_iterations": (0, 1e6)}
        for name, (low, high) in ranges.items():
            value = getattr(self, name)
            if not low <= value <= high:                    # a NaN fails this too
                raise ValueError(f"TrainConfig.{name} = {value!r} is outside the allowed range [{low}, {high}]")


def hidden_sizes(config) -> tuple:
    return tuple(int(size) for size in config.hidden.split(","))


class ActorCritic(nn.Module):
    """Actor and critic MLPs; a state-independent log-std. The actor's mean, clipped to [-1, 1], is the policy."""

    def __init__(self, obs_size=rock.OBS_SIZE, hidden=(512, 256, 128), activation="relu", init_std=1.0):
        super().__init__()
        act = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh}[activation]

        def mlp():
            layers, size = [], obs_size
            for width in hidden:
                layers += [nn.Linear(size, width), act()]
                size = width
            return nn.Sequential(*layers, nn.Linear(size, 1))

        self.actor, self.critic = mlp(), mlp()
        self.log_std = nn.Parameter(torch.full((1,), math.log(init_std)))
        self.hidden, self.activation = tuple(hidden), activation

    def forward(self, obs):
        return self.actor(obs), self.critic(obs).squeeze(-1)          # (B, 1), (B,)


def compute_gae(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Advantages and returns over a rollout; all arrays (T, N).

    next_values[t] is V(s_{t+1}); where an episode was cut off by the time limit it is the value of the cut-off
    state, where it terminated it is ignored. With d_t = terminated_t or truncated_t:
        delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma lam (1 - d_t) A_{t+1}
        R_t     = A_t + V(s_t)"""
    advantages = np.zeros_like(rewards)
    running = np.zeros_like(rewards[0])
    for t in reversed(range(len(rewards))):
        delta = rewards[t] + gamma * (1 - terminated[t]) * next_values[t] - values[t]
        running = delta + gamma * lam * (1 - np.maximum(terminated[t], truncated[t])) * running
        advantages[t] = running
    return advantages, advantages + values


def gaussian_log_prob(actions, mean, log_std):
    """log N(actions; mean, exp(log_std)), summed over action dimensions: (B,)."""
    return (-((actions - mean) ** 2) / (2 * log_std.exp() ** 2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)


def ppo_loss(mean, log_std, value, actions, old_log_prob, old_value, advantages, returns, clip, value_coef,
             entropy_coef):
    """The clipped surrogate, clipped value loss and entropy bonus on one minibatch; returns (loss, parts)."""
    ratio = torch.exp(gaussian_log_prob(actions, mean, log_std) - old_log_prob)                  # (B,)
    surrogate = -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()
    value_clipped = old_value + (value - old_value).clamp(-clip, clip)
    value_loss = torch.max((value - returns) ** 2, (value_clipped - returns) ** 2).mean()
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum()
    loss = surrogate + value_coef * value_loss - entropy_coef * entropy
    return loss, {"policy_loss": surrogate.item(), "value_loss": value_loss.item(), "entropy": entropy.item()}


def projection_actions(obs, ramp_rad=0.0) -> np.ndarray:
    """rock.ProjectionController's action (kd = 0, so a pure function of the newest frame) for a batch (B, 45).

    ramp_rad > 0 is the teacher for the warm start and the imitation term: the same, except that the jump from
    +1 to -1 at e = +-pi becomes a ramp over the last ramp_rad on each side (|action| <= (pi - |e|) / ramp_rad)."""
    error = rock.projection_error(obs)                                                                     # (B,)
    gain = rock.ProjectionController().kp
    action = np.clip(gain * error / rock.ACTION_SCALE_RAD_S, -1.0, 1.0)                                  # (B,)
    if ramp_rad > 0:
        action = np.sign(error) * np.minimum(np.abs(action), (np.pi - np.abs(error)) / ramp_rad)
    return action[:, None].astype(np.float32)                                                             # (B, 1)


def collect_demonstrations(envs, obs, steps, noise, rng, ramp_rad=0.0):
    """Observations and the projection teacher's actions on them, executing those actions plus noise."""
    all_obs, all_actions = [], []
    for _ in range(max(1, steps // len(obs))):
        labels = projection_actions(obs, ramp_rad)                                                      # (N, 1)
        executed = np.clip(labels + noise * rng.standard_normal(labels.shape), -1, 1).astype(np.float32)
        (next_obs, _, _, _, _, _), _ = envs.step(executed)
        all_obs.append(obs)
        all_actions.append(labels)
        obs = next_obs
    return np.concatenate(all_obs), np.concatenate(all_actions), obs


def behaviour_clone(model, obs, actions, epochs=20, batch=512, lr=1e-3) -> float:
    """Fits the actor's mean (clipped like the deployed policy) to actions by mean squared error; returns it."""
    optimizer = torch.optim.Adam(model.actor.parameters(), lr=lr)
    obs, actions = torch.as_tensor(obs), torch.as_tensor(actions)
    for _ in range(epochs):
        for index in torch.randperm(len(obs)).split(batch):
            loss = ((model.actor(obs[index]).clamp(-1, 1) - actions[index]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        return float(((model.actor(obs).clamp(-1, 1) - actions) ** 2).mean())


def imitation_weight(config, iteration: int, iterations: int) -> float:
    """The imitation term's weight at a PPO iteration (0-based): imitation_coef, times a linear ramp from 1 at the
    first iteration to imitation_end at the last."""
    progress = iteration / max(1, iterations - 1)
    return config.imitation_coef * (1.0 - (1.0 - config.imitation_end) * progress)


def robot_imitation_weights(config, terrains) -> np.ndarray:
    """Each robot's factor on the imitation term: 1 on flat ground, imitation_rough elsewhere."""
    return np.array([1.0 if terrain == "flat" else config.imitation_rough for terrain in terrains], np.float32)


def reward_weights(config) -> dict:
    weights = dict(rock.TaskConfig().reward_weights)
    for item in filter(None, config.reward.split(",")):
        name, _, value = item.partition("=")
        if name not in weights:
            raise ValueError(f"reward term {name!r} is not one of {sorted(weights)}")
        weights[name] = float(value)
    return weights


def _worker(conn, env_specs, max_steps):
    """One simulation process: steps its robots in turn, resets finished ones, returns stacked arrays."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the trainer's to handle (checkpoint, close)
    torch.set_num_threads(1)
    envs = [rock.RockEnv(**task) for task, _ in env_specs]
    obs = [env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, env_specs)]
    length, total = [0] * len(envs), [0.0] * len(envs)
    while True:
        command, actions = conn.recv()
        if command == "observe":
            conn.send(np.stack(obs))
            continue
        if command == "close":
            for env in envs:
                env.close()
            conn.close()
            return
        rows, finished = [], []
        for i, (env, action) in enumerate(zip(envs, actions)):
            o, reward, terminated, truncated, info = env.step(action)
            length[i] += 1
            total[i] += reward
            truncated = truncated or length[i] >= max_steps
            final = o
            if terminated or truncated:
                finished.append(total[i])
                o, _ = env.reset()
                length[i], total[i] = 0, 0.0
            along = float(info["velocity"][:2] @ info["command"])
            obs[i] = o
            rows.append((o, reward, terminated, truncated and not terminated, final, along))
        conn.send(([np.stack(column) for column in zip(*rows)], finished))


class VecRock:
    """num_envs robots in num_workers processes; step(actions) -> obs, rewards, terminated, truncated, final_obs."""

    def __init__(self, config: TrainConfig, seed_offset: int = 0):
        terrains = config.terrains.split(",")
        weights = reward_weights(config)
        modes = config.command_modes.split(",")
        self.terrains = [terrains[i % len(terrains)] for i in range(config.num_envs)]
        specs = [({"terrain": self.terrains[i], "command_mode": modes[i % len(modes)],
                   "randomize": config.randomize, "reward_weights": weights,
                   **({} if config.coast else {"coast_steps": 0})}, config.seed + 1000 * i + seed_offset)
                 for i in range(config.num_envs)]
        context = mp.get_context("spawn")
        self.shares = np.array_split(np.arange(config.num_envs), config.num_workers)
        self.pipes, self.processes = [], []
        max_steps = int(round(rock.TaskConfig().episode_s / rock.RockParams().control_period_s))
        for share in self.shares:
            parent, child = context.Pipe()
            process = context.Process(target=_worker, args=(child, [specs[i] for i in share], max_steps), daemon=True)
            process.start()
            self.pipes.append(parent)
            self.processes.append(process)

    def observations(self):
        """The robots' current observations (num_envs, OBS_SIZE)."""
        for pipe in self.pipes:
            pipe.send(("observe", None))
        return np.concatenate([pipe.recv() for pipe in self.pipes])

    def step(self, actions):
        for pipe, share in zip(self.pipes, self.shares):
            pipe.send(("step", actions[share]))
        parts, finished = [], []
        for pipe in self.pipes:
            columns, done = pipe.recv()
            parts.append(columns)
            finished += done
        return [np.concatenate(column) for column in zip(*parts)], finished

    def close(self):
        for pipe, process in zip(self.pipes, self.processes):
            pipe.send(("close", None))
            process.join(timeout=10)


def _save_atomic(state, path):
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)                          # a crash mid-write never leaves a half checkpoint


def _check_checkpoint(state, hidden, path):
    spec = [tuple(item) for item in state.get("obs_spec", [])]
    if spec != [tuple(item) for item in rock.OBS_SPEC] or state.get("obs_history") != rock.OBS_HISTORY:
        raise ValueError(f"{path}: its observation definition ({len(spec)} values x {state.get('obs_history')}) "
                         f"is not rock.OBS_SPEC ({len(rock.OBS_SPEC)} x {rock.OBS_HISTORY}); retrain for this one")
    if tuple(state["hidden"]) != tuple(hidden):
        raise ValueError(f"{path}: network hidden layers {tuple(state['hidden'])} do not match {tuple(hidden)}")


def train(config: TrainConfig) -> dict:
    """Trains, logging one line per iteration; returns the final figures and the checkpoint path."""
    os.makedirs(config.run_dir, exist_ok=True)
    random.seed(config.seed)                       # everything seeded in one place
    np.random.seed(config.seed)
    torch.manual_seed(config.seed)
    model = ActorCritic(hidden=hidden_sizes(config), activation=config.activation, init_std=config.init_std)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    iteration, steps_done, elapsed_before, lr = 0, 0, 0.0, config.learning_rate
    if config.resume:
        state = torch.load(config.resume, weights_only=False)
        _check_checkpoint(state, hidden_sizes(config), config.resume)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        iteration, steps_done, elapsed_before, lr = state["iteration"], state["steps"], state["elapsed_s"], state["lr"]
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(state["numpy_rng"])
    checkpoint_path = os.path.join(config.run_dir, "checkpoint.pt")
    csv_path = os.path.join(config.run_dir, "log.csv")
    batch = config.num_envs * config.steps_per_env
    iterations = math.ceil(max(0, config.total_steps - config.warm_start_steps) / batch)   # warm start counts
    start = time.time()                                      # wall time counts the warm start too
    envs = VecRock(config, seed_offset=iteration)            # a resumed run gets fresh, different robots
    obs = envs.observations()
    robot_imitation = robot_imitation_weights(config, envs.terrains)                              # (N,)
    if config.warm_start_steps and iteration == 0:
        t0 = time.time()
        demo_obs, demo_actions, obs = collect_demonstrations(envs, obs, config.warm_start_steps,
                                                             config.warm_start_noise, np.random.default_rng(config.seed),
                                                             config.teacher_ramp_rad)
        torch.set_num_threads(2)
        mse = behaviour_clone(model, demo_obs, demo_actions)
        steps_done += len(demo_obs)
        print(f"warm start: {len(demo_obs)} projection-controller steps, imitation MSE {mse:.4f}, "
              f"{time.time() - t0:.0f} s", flush=True)
    returns_seen = []

    def save():
        _save_atomic({"model": model.state_dict(), "optimizer": optimizer.state_dict(), "config": asdict(config),
                      "iteration": iteration, "steps": steps_done, "elapsed_s": elapsed_before + time.time() - start,
                      "lr": lr, "hidden": model.hidden, "activation": model.activation,
                      "obs_spec": [list(item) for item in rock.OBS_SPEC], "obs_history": rock.OBS_HISTORY,
                      "torch_rng": torch.get_rng_state(), "numpy_rng": np.random.get_state()}, checkpoint_path)

    fresh_log = not (config.resume and os.path.exists(csv_path))
    log_file = open(csv_path, "a" if not fresh_log else "w", newline="")
    log = csv.writer(log_file)
    if fresh_log:
        log.writerow(["iteration", "steps", "steps_per_s", "sim_steps_per_s", "mean_return", "velocity_along_m_s",
                      "policy_loss", "value_loss", "entropy", "lr", "std", "elapsed_s"])
    try:
        while iteration < iterations:
            t0 = time.time()
            T, N = config.steps_per_env, config.num_envs
            buf = {k: np.zeros((T, N), np.float32) for k in ("rewards", "values", "next_values", "terminated",
                                                           "truncated", "log_prob", "along")}
            buf_obs, buf_act = np.zeros((T, N, rock.OBS_SIZE), np.float32), np.zeros((T, N, 1), np.float32)
            torch.set_num_threads(1)
            t_sim = 0.0
            with torch.no_grad():
                for t in range(T):
                    mean, value = model(torch.as_tensor(obs))                           # (N, 1), (N,)
                    action = mean + model.log_std.exp() * torch.randn_like(mean)                # (N, 1)
                    log_prob = gaussian_log_prob(action, mean, model.log_std)                  # (N,)
                    ts = time.time()
                    (next_obs, reward, terminated, truncated, final, along), finished = envs.step(action.numpy())
                    t_sim += time.time() - ts
                    returns_seen = (returns_seen + finished)[-50:]
                    buf_obs[t], buf_act[t] = obs, action.numpy()
                    buf["rewards"][t], buf["values"][t], buf["log_prob"][t] = reward, value.numpy(), log_prob.numpy()
                    buf["terminated"][t], buf["truncated"][t], buf["along"][t] = terminated, truncated, along
                    # Critical: bootstrap a cut-off episode from the value of the state it was cut off in.
                    buf["next_values"][t] = model.critic(torch.as_tensor(final)).squeeze(-1).numpy() \
                        if truncated.any() else 0.0        # filled from values[t + 1] below where not cut off
                    obs = next_obs
            # V(s_{t+1}) is the next step's value, except where an episode ended (then the final state's, above).
            ended = np.maximum(buf["terminated"], buf["truncated"]) > 0
            following = np.concatenate([buf["values"][1:], model.critic(torch.as_tensor(obs)).squeeze(-1)
                                        .detach().numpy()[None]])
            buf["next_values"] = np.where(ended, buf["next_values"], following)
            advantages, returns = compute_gae(buf["rewards"], buf["values"], buf["next_values"], buf["terminated"],
                                              buf["truncated"], config.gamma, config.gae_lambda)
            torch.set_num_threads(2)
            flat = lambda x: torch.as_tensor(x.reshape(T * N, *x.shape[2:]))     # noqa: E731
            b_obs, b_act, b_logp = flat(buf_obs), flat(buf_act), flat(buf["log_prob"])
            b_val, b_adv, b_ret = flat(buf["values"]), flat(advantages), flat(returns)
            b_teacher = torch.as_tensor(projection_actions(b_obs.numpy(), config.teacher_ramp_rad)) \
                if config.imitation_coef else None
            b_imitation = torch.as_tensor(np.tile(robot_imitation, T))          # (T * N,), rows are t * N + robot
            b_adv = (b_adv - b_adv.mean()) / (b_adv.std() + 1e-8)
            with torch.no_grad():
                old_mean = model.actor(b_obs)
                old_std = model.log_std.exp().detach().clone()
            parts_sum = {}
            critic_only = iteration < config.critic_warmup_iterations
            imitation = imitation_weight(config, iteration, iterations)
            for _ in range(config.epochs):
                for index in torch.randperm(T * N).chunk(config.minibatches):
                    mean, value = model(b_obs[index])
                    if config.desired_kl > 0 and not critic_only:               # adaptive lr (rsl_rl)
                        with torch.no_grad():
                            std = model.log_std.exp()
                            kl = (torch.log(std / old_std) + (old_std ** 2 + (old_mean[index] - mean) ** 2)
                                  / (2 * std ** 2) - 0.5).sum(-1).mean().item()
                        if kl > 2 * config.desired_kl:
                            lr = max(1e-5, lr / 1.5)
                        elif 0 < kl < config.desired_kl / 2:
                            lr = min(1e-2, lr * 1.5)
                        for group in optimizer.param_groups:
                            group["lr"] = lr
                    loss, parts = ppo_loss(mean, model.log_std, value, b_act[index], b_logp[index], b_val[index],
                                           b_adv[index], b_ret[index], config.clip, config.value_coef,
                                           config.entropy_coef)
                    if b_teacher is not None:
                        squared = ((mean.clamp(-1, 1) - b_teacher[index]) ** 2).squeeze(-1)       # (B,)
                        loss = loss + imitation * (b_imitation[index] * squared).mean()
                    if critic_only:
                        loss = config.value_coef * ((value - b_ret[index]) ** 2).mean()
                    optimizer.zero_grad()
                    loss.backward()
                    nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
                    optimizer.step()
                    for key, value_ in parts.items():
                        parts_sum[key] = parts_sum.get(key, 0.0) + value_ / (config.epochs * config.minibatches)
            iteration += 1
            steps_done += batch
            dt = time.time() - t0
            elapsed = elapsed_before + time.time() - start
            rate = batch / dt
            mean_return = float(np.mean(returns_seen)) if returns_seen else float("nan")
            along = float(buf["along"].mean())
            left = (iterations - iteration) * dt
            print(f"it {iteration:4d}/{iterations} | steps {steps_done:9d} | {rate:6.0f} steps/s "
                  f"(sim {batch / t_sim:6.0f}) | return {mean_return:7.2f} | v.d {along:+.3f} m/s | "
                  f"std {model.log_std.exp().item():.2f} | lr {lr:.1e} | left {left / 60:5.1f} min", flush=True)
            log.writerow([iteration, steps_done, round(rate), round(batch / t_sim), round(mean_return, 4),
                          round(along, 4), round(parts_sum["policy_loss"], 6), round(parts_sum["value_loss"], 6),
                          round(parts_sum["entropy"], 6), lr, round(model.log_std.exp().item(), 4), round(elapsed, 1)])
            log_file.flush()
            if iteration % config.checkpoint_every == 0:
                save()
        save()
    except KeyboardInterrupt:
        save()
        print(f"interrupted: checkpoint at iteration {iteration} in {checkpoint_path}; resume with "
              f"--resume {checkpoint_path}", flush=True)
        raise
    finally:
        log_file.close()
        envs.close()
    plot_learning_curve(csv_path, os.path.join(config.run_dir, "learning_curve.png"))
    return {"checkpoint": checkpoint_path, "iteration": iteration, "steps": steps_done,
            "elapsed_s": elapsed_before + time.time() - start, "first_losses": parts_sum}


def plot_learning_curve(csv_path, png_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    with open(csv_path) as f:
        rows = list(csv.DictReader(f))
    steps = [int(r["steps"]) / 1e6 for r in rows]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(10, 3.5))
    ax1.plot(steps, [float(r["mean_return"]) for r in rows])
    ax1.set_xlabel("environment steps (millions)")
    ax1.set_ylabel("mean episode return")
    ax2.plot(steps, [float(r["velocity_along_m_s"]) for r in rows])
    ax2.set_xlabel("environment steps (millions)")
    ax2.set_ylabel("velocity along command (m/s), rollouts")
    fig.tight_layout()
    fig.savefig(png_path, dpi=100)
    plt.close(fig)


class PolicyController:
    """The trained actor's mean as a controller: obs (45,) -> action (1,) in [-1, 1], deterministic."""

    def __init__(self, model: ActorCritic):
        self.model = model.eval()

    def __call__(self, obs):
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (rock.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the policy takes ({rock.OBS_SIZE},)")
        with torch.no_grad():
            return self.model.actor(torch.from_numpy(obs)[None])[0].clamp(-1, 1).numpy()


def load_policy(path, hidden=(512, 256, 128)) -> PolicyController:
    """A controller from a checkpoint; another network shape or observation definition raises ValueError."""
    state = torch.load(path, weights_only=False, map_location="cpu")
    _check_checkpoint(state, hidden, path)
    model = ActorCritic(hidden=hidden, activation=state["activation"])
    model.load_state_dict(state["model"])
    return PolicyController(model)


def ship(checkpoint, path=SHIPPED_POLICY) -> str:
    """The policy part of a checkpoint (weights, shapes, observation definition, config, steps, time), without the
    optimiser and RNG state: what policies/ holds and load_policy reads. Written atomically."""
    state = torch.load(checkpoint, weights_only=False, map_location="cpu")
    keep = ("model", "hidden", "activation", "obs_spec", "obs_history", "config", "iteration", "steps", "elapsed_s")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    _save_atomic({key: state[key] for key in keep}, path)
    return path


def _parse_args() -> TrainConfig:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if f.type is bool or f.type == "bool":
            parser.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        else:
            parser.add_argument(flag, type=type(f.default), default=f.default)
    return TrainConfig(**vars(parser.parse_args()))


if __name__ == "__main__":
    print(train(_parse_args()))
