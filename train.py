"""PPO from scratch in plain PyTorch, training the paper's [512, 256, 128] policy for RockEnv.

    python train.py --total-steps 600000 --run-dir runs/ppo       # Ctrl-C, then --resume to go on
    python train.py --help                                         # every setting, with its range

One iteration (after rsl_rl): act in num_envs robots for steps_per_env steps, store, compute GAE
returns, then epochs x minibatches of clipped-surrogate updates with the learning rate adapted to a
KL target. Simulation runs in num_workers processes, each stepping its share of the robots in turn.
A recipe that adds to PPO (recipe.py) does so through one seam, the Extension class below.
"""
from dataclasses import asdict, dataclass, fields
import argparse
import ast
import csv
import inspect
import math
import multiprocessing as mp
import os
import random
import signal
import sys
import time

import numpy as np

# Idle OpenMP threads sleep instead of spinning: set before torch starts its thread pool. Spinning,
# a PPO update took 1.24 s alone and 2.60 s beside two busy processes; sleeping, 0.32 and 1.02 s.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
import torch  # noqa: E402
import torch.nn as nn  # noqa: E402

import rock
import shell

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED_POLICY = os.path.join(HERE, "policies", "rock_policy.pt")
ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh}


@dataclass
class TrainConfig:
    """PPO for RockEnv; the defaults are the authors' settings where the paper gives them."""
    total_steps: int = 3_000_000
    """Environment steps in all (the authors: 52-180 million on a GPU; 0.5-5 million on 2 cores)."""
    num_envs: int = 32
    """Robots simulated in parallel; 16-64. More: steadier gradients, fewer updates per step."""
    num_workers: int = 2
    """Simulation processes; one per free core."""
    steps_per_env: int = 64
    """Rollout length per robot per iteration (authors: 64); 32-128."""
    terrains: str = "rough,flat"
    """Comma-separated terrains ("rough", "flat"), given to the robots in turn."""
    command_modes: str = "direction"
    """Comma-separated command modes ("direction": the authors' random directions; "waypoints":
    heading for random points, as the rectangle's operator does), given to the robots in turn."""
    coast: bool = True
    """Force the action to 0 for 100 of every 400 steps, as the authors trained."""
    randomize: bool = True
    """Domain randomisation (friction, masses, centres of mass, velocity-loop gain)."""
    firmware_loop: bool = False
    """Simulate the firmware's loop (rock.RockParams.firmware_loop): the voltage law once per step
    from the speed sensed at its start, applied after the sensing-to-action delay."""
    reward: str = ""
    """Reward weights to change, "name=value,..." over rock.REWARD_WEIGHTS; "" keeps them all."""
    learning_rate: float = 1e-3
    """Initial Adam step size; 1e-4..3e-3. The KL rule adapts it."""
    desired_kl: float = 0.01
    """KL target per minibatch for the adaptive learning rate (authors: 0.01); 0 keeps it fixed."""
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
    """Initial action standard deviation (actions are in [-1, 1]); 0.2-1."""
    hidden: str = "512,256,128"
    """Hidden layer sizes of actor and critic (the paper's)."""
    activation: str = "relu"
    """relu (int8 friendly, the authors'), elu or tanh."""
    seed: int = 0
    """Seeds torch, numpy, random and the robots (robot i gets seed + 1000 i)."""
    run_dir: str = "runs/default"
    """Where the checkpoint and CSV log go."""
    checkpoint_every: int = 10
    """Iterations between checkpoints (also written at the end, on Ctrl-C and on SIGTERM)."""
    resume: str = ""
    """A checkpoint to continue from: its own settings are used, only total_steps may change."""

    def __post_init__(self):
        if self.num_envs * self.steps_per_env < 2 * self.minibatches:
            raise ValueError(f"num_envs x steps_per_env = {self.num_envs * self.steps_per_env} "
                             f"samples cannot fill {self.minibatches} minibatches of at least 2 "
                             "(advantages are normalised per batch); use more robots or steps")
        shell.check_ranges(self, {
            "total_steps": (1, 1e9), "num_envs": (1, 4096), "num_workers": (1, self.num_envs),
            "steps_per_env": (1, 4096), "learning_rate": (1e-7, 1.0), "desired_kl": (0.0, 1.0),
            "gamma": (0.0, 1.0), "gae_lambda": (0.0, 1.0), "clip": (0.01, 1.0), "epochs": (1, 100),
            "minibatches": (1, self.num_envs * self.steps_per_env // 2), "value_coef": (0.0, 100.0),
            "entropy_coef": (0.0, 1.0), "max_grad_norm": (1e-6, 1e6), "init_std": (1e-3, 10.0),
            "checkpoint_every": (1, 1e9)})
        for name, allowed in (("terrains", ("flat", "rough")),
                              ("command_modes", ("direction", "waypoints"))):
            bad = [item for item in getattr(self, name).split(",") if item not in allowed]
            if bad:
                raise ValueError(f"TrainConfig.{name} = {getattr(self, name)!r}: {bad} not in "
                                 f"{allowed}")
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"TrainConfig.activation = {self.activation!r} is not one of "
                             f"{sorted(ACTIVATIONS)}")
        hidden_sizes(self.hidden)
        reward_weights(self.reward)


def hidden_sizes(text: str) -> tuple:
    """"512,256,128" -> (512, 256, 128); each size an integer in [1, 4096]."""
    try:
        sizes = tuple(int(size) for size in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or not all(1 <= size <= 4096 for size in sizes):
        raise ValueError(f"TrainConfig.hidden = {text!r} must be comma-separated integers in "
                         "[1, 4096], like '512,256,128'")
    return sizes


def reward_weights(text: str) -> dict:
    """rock.REWARD_WEIGHTS with the "name=value,..." overrides of TrainConfig.reward."""
    weights = dict(rock.REWARD_WEIGHTS)
    for item in filter(None, text.split(",")):
        name, _, value = item.partition("=")
        if name not in weights:
            raise ValueError(f"reward term {name!r} is not one of {sorted(weights)}")
        try:
            weights[name] = float(value)
        except ValueError:
            raise ValueError(f"TrainConfig.reward: {item!r} must be name=number") from None
        if not math.isfinite(weights[name]):
            raise ValueError(f"TrainConfig.reward: {item!r} must be a finite number")
    return weights


class ActorCritic(nn.Module):
    """Actor and critic MLPs; a state-independent log-std. The actor's mean, clipped to [-1, 1], is
    the policy."""

    def __init__(self, obs_size=rock.OBS_SIZE, hidden=(512, 256, 128), activation="relu",
                 init_std=1.0):
        super().__init__()

        def mlp():
            layers, size = [], obs_size
            for width in hidden:
                layers += [nn.Linear(size, width), ACTIVATIONS[activation]()]
                size = width
            return nn.Sequential(*layers, nn.Linear(size, 1))

        self.actor, self.critic = mlp(), mlp()
        self.log_std = nn.Parameter(torch.full((1,), math.log(init_std)))
        self.hidden, self.activation = tuple(hidden), activation

    def forward(self, obs):
        return self.actor(obs), self.critic(obs).squeeze(-1)                      # (B, 1), (B,)


def compute_gae(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Advantages and returns over a rollout; all arrays (T, N).

    next_values[t] is V(s_{t+1}); where an episode was cut off by the time limit it is the value of
    the cut-off state, where it terminated it is ignored. With d_t = terminated_t or truncated_t:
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
    return (-((actions - mean) ** 2) / (2 * log_std.exp() ** 2) - log_std
            - 0.5 * math.log(2 * math.pi)).sum(-1)


def ppo_loss(mean, log_std, value, actions, old_log_prob, old_value, advantages, returns, clip,
             value_coef, entropy_coef):
    """The clipped surrogate, clipped value loss and entropy bonus on one minibatch; (loss,
    parts)."""
    ratio = torch.exp(gaussian_log_prob(actions, mean, log_std) - old_log_prob)          # (B,)
    surrogate = -torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages).mean()
    value_clipped = old_value + (value - old_value).clamp(-clip, clip)
    value_loss = torch.max((value - returns) ** 2, (value_clipped - returns) ** 2).mean()
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum()
    loss = surrogate + value_coef * value_loss - entropy_coef * entropy
    return loss, {"policy_loss": surrogate.item(), "value_loss": value_loss.item(),
                  "entropy": entropy.item()}


class Extension:
    """The seam through which a recipe adds to PPO; this base class is plain PPO.

    warm_start runs once before the first iteration and returns (obs, environment steps it used);
    minibatch_loss gets the PPO loss of one minibatch and returns (loss to minimise, whether the
    learning rate adapts to the KL this minibatch)."""

    def warm_start(self, model, envs, obs, config) -> tuple:
        return obs, 0

    def minibatch_loss(self, loss, mean, value, batch: dict, iteration, iterations) -> tuple:
        return loss, True

    def settings(self) -> dict:
        """What the checkpoint records of the extension (recipe.py restores it on a resume)."""
        return {}


def _worker(conn, env_specs):
    """One simulation process: steps its robots in turn, resets finished ones, returns arrays."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the trainer's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    torch.set_num_threads(1)
    envs = [rock.RockEnv(**task) for task, _ in env_specs]
    obs = [env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, env_specs)]
    total = [0.0] * len(envs)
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
            total[i] += reward
            final = o
            if terminated or truncated:
                finished.append(total[i])
                o, _ = env.reset()
                total[i] = 0.0
            along = float(info["velocity"][:2] @ info["command"])
            obs[i] = o
            rows.append((o, reward, terminated, truncated and not terminated, final, along))
        conn.send(([np.stack(column) for column in zip(*rows)], finished))


def robot_terrains(config: TrainConfig) -> list:
    """The terrain of each robot: config.terrains given out in turn."""
    terrains = config.terrains.split(",")
    return [terrains[i % len(terrains)] for i in range(config.num_envs)]


class VecRock:
    """num_envs robots in num_workers processes; step(actions) -> (obs, rewards, terminated,
    truncated, final_obs, velocity along the command), finished episodes' returns."""

    def __init__(self, config: TrainConfig, seed_offset: int = 0):
        modes, weights = config.command_modes.split(","), reward_weights(config.reward)
        terrains = robot_terrains(config)
        specs = [({"terrain": terrains[i], "command_mode": modes[i % len(modes)],
                   "randomize": config.randomize, "reward_weights": weights,
                   "params": rock.RockParams(firmware_loop=config.firmware_loop),
                   **({} if config.coast else {"coast_steps": 0})},
                  config.seed + 1000 * i + seed_offset) for i in range(config.num_envs)]
        context = mp.get_context("spawn")
        self.shares = np.array_split(np.arange(config.num_envs), config.num_workers)
        self.pipes, self.processes = [], []
        from train import _worker as worker     # by its module's name, even under python train.py
        main = sys.modules["__main__"]
        hidden = {k: main.__dict__.pop(k) for k in ("__file__", "__spec__") if k in main.__dict__}
        main.__spec__ = None
        try:        # the workers need nothing of __main__: a script of notebook cells with no
            for share in self.shares:       # `if __name__ == "__main__"` is not run again in each
                parent, child = context.Pipe()
                process = context.Process(target=worker, args=(child, [specs[i] for i in share]),
                                          daemon=True)
                process.start()
                self.pipes.append(parent)
                self.processes.append(process)
        finally:
            del main.__spec__
            main.__dict__.update(hidden)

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
            try:
                pipe.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()


def collect_rollout(model, envs, obs, steps):
    """steps x num_envs transitions with the stochastic policy; returns (buffer of (T, N) arrays,
    the next observations, returns of the episodes that finished)."""
    torch.set_num_threads(1)  # small batches: a second thread only spins against the workers
    n = len(obs)
    names = ("rewards", "values", "next_values", "terminated", "truncated", "log_prob", "along")
    buf = {k: np.zeros((steps, n), np.float32) for k in names}                      # (T, N) each
    buf["obs"] = np.zeros((steps, n, rock.OBS_SIZE), np.float32)
    buf["actions"] = np.zeros((steps, n, 1), np.float32)
    finished_returns = []
    with torch.no_grad():
        for t in range(steps):
            mean, value = model(torch.as_tensor(obs))                                # (N, 1), (N,)
            action = mean + model.log_std.exp() * torch.randn_like(mean)              # (N, 1)
            columns, finished = envs.step(action.numpy())
            next_obs, reward, terminated, truncated, final, along = columns
            finished_returns += finished
            buf["obs"][t], buf["actions"][t], buf["values"][t] = obs, action.numpy(), value.numpy()
            buf["log_prob"][t] = gaussian_log_prob(action, mean, model.log_std).numpy()
            buf["rewards"][t], buf["along"][t] = reward, along
            buf["terminated"][t], buf["truncated"][t] = terminated, truncated
            # Critical: bootstrap a cut-off episode from the value of the state it was cut off in.
            if truncated.any():
                buf["next_values"][t] = model.critic(torch.as_tensor(final)).squeeze(-1).numpy()
            obs = next_obs
        # V(s_{t+1}) is the next step's value, except where an episode ended (then the final
        # state's, above).
        ended = np.maximum(buf["terminated"], buf["truncated"]) > 0
        last = model.critic(torch.as_tensor(obs)).squeeze(-1).numpy()[None]
        following = np.concatenate([buf["values"][1:], last])
        buf["next_values"] = np.where(ended, buf["next_values"], following)
    return buf, obs, finished_returns


def update(model, optimizer, buf, config, extension, iteration, iterations, lr) -> tuple:
    """epochs x minibatches of PPO updates on one rollout; returns (mean loss parts, new lr)."""
    torch.set_num_threads(2)            # the workers wait now: both cores for the update
    T, N = buf["rewards"].shape
    advantages, returns = compute_gae(buf["rewards"], buf["values"], buf["next_values"],
                                      buf["terminated"], buf["truncated"], config.gamma,
                                      config.gae_lambda)
    flat = {"obs": buf["obs"], "actions": buf["actions"], "log_prob": buf["log_prob"],
            "values": buf["values"], "advantages": advantages, "returns": returns}
    # row t N + robot
    b = {k: torch.as_tensor(v.reshape(T * N, *v.shape[2:])) for k, v in flat.items()}
    b["robot"] = torch.arange(T * N) % N
    b["advantages"] = (b["advantages"] - b["advantages"].mean()) / (b["advantages"].std() + 1e-8)
    with torch.no_grad():
        old_mean, old_std = model.actor(b["obs"]), model.log_std.exp().detach().clone()
    parts_sum = {}
    for _ in range(config.epochs):
        for index in torch.randperm(T * N).chunk(config.minibatches):
            mb = {k: v[index] for k, v in b.items()}
            mean, value = model(mb["obs"])
            loss, parts = ppo_loss(mean, model.log_std, value, mb["actions"], mb["log_prob"],
                                   mb["values"], mb["advantages"], mb["returns"], config.clip,
                                   config.value_coef, config.entropy_coef)
            loss, adapt = extension.minibatch_loss(loss, mean, value, mb, iteration, iterations)
            # Adaptive learning rate (rsl_rl): KL of the minibatch's new policy from the rollout's.
            if config.desired_kl > 0 and adapt:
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
            optimizer.zero_grad()
            loss.backward()
            nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
            optimizer.step()
            for key, part in parts.items():
                share = part / (config.epochs * config.minibatches)
                parts_sum[key] = parts_sum.get(key, 0.0) + share
    return parts_sum, lr


LOG_COLUMNS = ["iteration", "steps", "steps_per_s", "sim_steps_per_s", "mean_return",
               "velocity_along_m_s", "policy_loss", "value_loss", "entropy", "lr", "std",
               "elapsed_s"]
PROGRESS = ("columns: iteration/of | environment steps | steps/s overall (rollout alone) | mean\n"
            "return of the last 50 finished episodes ('-' until one ends: episodes last 10 s) |\n"
            "mean velocity along the command in the rollout | action std | learning rate | time "
            "left")


def train(config: TrainConfig, extension: Extension | None = None) -> dict:
    """Trains, printing one line per iteration; returns the final figures and the checkpoint
    path."""
    extension = extension or Extension()
    random.seed(config.seed)                       # everything seeded in one place
    np.random.seed(config.seed)
    torch.manual_seed(config.seed)
    model = ActorCritic(hidden=hidden_sizes(config.hidden), activation=config.activation,
                        init_std=config.init_std)
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    iteration, steps_done, elapsed_before, lr = 0, 0, 0.0, config.learning_rate
    if config.resume:
        state = load_checkpoint(config.resume)
        _check_resume(state, config, extension)
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        iteration, steps_done, elapsed_before, lr = (state[k] for k in ("iteration", "steps",
                                                                         "elapsed_s", "lr"))
        torch.set_rng_state(state["torch_rng"])
        np.random.set_state(_numpy_rng_state(state["numpy_rng"]))
        if steps_done >= config.total_steps:
            raise ValueError(f"{config.resume} has already trained {steps_done} steps: give "
                             f"total_steps above that to go on (it is {config.total_steps})")
    os.makedirs(config.run_dir, exist_ok=True)
    checkpoint_path = os.path.join(config.run_dir, "checkpoint.pt")
    csv_path = os.path.join(config.run_dir, "log.csv")
    _trim_log(csv_path, iteration)                 # rows after the checkpoint are trained again
    batch = config.num_envs * config.steps_per_env
    start = time.time()                                      # wall time counts the warm start too
    envs = VecRock(config, seed_offset=iteration)            # a resumed run gets fresh robots
    returns_seen, parts = [], {}

    def save():
        _save_atomic({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                      "config": asdict(config), "extension": extension.settings(),
                      "iteration": iteration, "steps": steps_done, "lr": lr,
                      "elapsed_s": elapsed_before + time.time() - start, **_network_record(model),
                      "torch_rng": torch.get_rng_state(), "numpy_rng": _numpy_rng_state()},
                     checkpoint_path)

    previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
    log_file = open(csv_path, "a", newline="")
    log = csv.writer(log_file)
    if iteration == 0:
        log.writerow(LOG_COLUMNS)
    try:
        obs = envs.observations()
        if iteration == 0:
            obs, warm_steps = extension.warm_start(model, envs, obs, config)
            steps_done += warm_steps
        iterations = iteration + math.ceil(max(0, config.total_steps - steps_done) / batch)
        print(PROGRESS, flush=True)
        while iteration < iterations:
            t0 = time.time()
            buf, obs, finished = collect_rollout(model, envs, obs, config.steps_per_env)
            t_sim = time.time() - t0
            returns_seen = (returns_seen + finished)[-50:]
            parts, lr = update(model, optimizer, buf, config, extension, iteration, iterations, lr)
            iteration += 1
            steps_done += batch
            dt = time.time() - t0
            mean_return = float(np.mean(returns_seen)) if returns_seen else float("nan")
            shown = f"{mean_return:7.2f}" if returns_seen else "      -"
            along, std = float(buf["along"].mean()), model.log_std.exp().item()
            print(f"it {iteration:4d}/{iterations} | steps {steps_done:9d} | {batch / dt:6.0f} "
                  f"steps/s (sim {batch / t_sim:6.0f}) | return {shown} | v.d {along:+.3f} m/s | "
                  f"std {std:.2f} | lr {lr:.1e} | left {(iterations - iteration) * dt / 60:5.1f} "
                  "min", flush=True)
            log.writerow([iteration, steps_done, round(batch / dt), round(batch / t_sim),
                          round(mean_return, 4), round(along, 4), round(parts["policy_loss"], 6),
                          round(parts["value_loss"], 6), round(parts["entropy"], 6), lr,
                          round(std, 4), round(elapsed_before + time.time() - start, 1)])
            if not all(map(math.isfinite, (*parts.values(), std))):
                raise FloatingPointError(f"iteration {iteration}: the loss is not finite "
                                         f"({parts}); lower learning_rate or entropy_coef")
            if iteration % config.checkpoint_every == 0:
                log_file.flush()
                save()
        log_file.flush()
        save()
    except KeyboardInterrupt:
        log_file.flush()
        save()
        print(f"interrupted: checkpoint at iteration {iteration} in {checkpoint_path}; go on with "
              f"python train.py --resume {checkpoint_path}", flush=True)
        raise
    finally:
        signal.signal(signal.SIGTERM, previous_sigterm)
        log_file.close()
        envs.close()
    return {"checkpoint": checkpoint_path, "log": csv_path, "iteration": iteration,
            "steps": steps_done, "elapsed_s": elapsed_before + time.time() - start,
            "first_losses": parts}


def _numpy_rng_state(saved=None):
    """numpy's global RNG state as plain tensors and numbers (what weights_only loading accepts), or
    back from them."""
    if saved is None:
        name, keys, position, has_gauss, gauss = np.random.get_state()
        return {"name": name, "keys": torch.as_tensor(keys.astype(np.int64)),
                "position": int(position), "has_gauss": int(has_gauss), "gauss": float(gauss)}
    return (saved["name"], saved["keys"].numpy().astype(np.uint32), saved["position"],
            saved["has_gauss"], saved["gauss"])


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")          # SIGTERM saves like Ctrl-C


def _trim_log(csv_path, iteration):
    """Keep the log's rows up to the checkpoint's iteration (atomically); none for a fresh run."""
    if not os.path.exists(csv_path):
        return
    with open(csv_path, newline="") as f:
        rows = [row for row in csv.reader(f)]
    keep = [rows[0]] + [row for row in rows[1:] if row and int(row[0]) <= iteration] \
        if iteration and rows else []
    with open(csv_path + ".tmp", "w", newline="") as f:
        csv.writer(f).writerows(keep)
    os.replace(csv_path + ".tmp", csv_path)


def _save_atomic(state, path):
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a half checkpoint


def _network_record(model: ActorCritic) -> dict:
    """What rebuilds the network and checks its inputs (nanoGPT's model_args)."""
    return {"hidden": model.hidden, "activation": model.activation,
            "obs_spec": [list(item) for item in rock.OBS_SPEC], "obs_history": rock.OBS_HISTORY}


def load_checkpoint(path) -> dict:
    """A checkpoint or shipped policy, loaded without running code (weights_only); ValueError naming
    the file for anything that is not one of ours."""
    try:
        state = torch.load(path, weights_only=True, map_location="cpu")
    except FileNotFoundError:
        raise
    except Exception as error:                    # corrupt, truncated, empty, or a pickle with code
        detail = str(error).splitlines()[0][:200] if str(error) else "no detail"
        raise ValueError(f"{path}: not a readable rock checkpoint ({type(error).__name__}: "
                         f"{detail})") from None
    missing = [k for k in ("model", "hidden", "activation", "obs_spec", "obs_history")
               if not isinstance(state, dict) or k not in state]
    if missing:
        raise ValueError(f"{path}: not a rock checkpoint (missing {missing}); train.py writes them")
    spec = [tuple(item) for item in state["obs_spec"]]
    ours = [tuple(item) for item in rock.OBS_SPEC]
    if spec != ours or state["obs_history"] != rock.OBS_HISTORY:
        diff = next((f"position {k}: {a} here, {b} in the file"
                     for k, (a, b) in enumerate(zip(ours, spec)) if a != b),
                    f"{len(ours)} values here, {len(spec)} in the file")
        raise ValueError(f"{path}: its observation definition differs from rock.OBS_SPEC ({diff}; "
                         f"history {state['obs_history']} vs {rock.OBS_HISTORY}); retrain for it")
    return state


def _check_resume(state, config, extension):
    if "optimizer" not in state:
        raise ValueError(f"{config.resume}: a shipped policy, not a training checkpoint (no "
                         "optimiser state)")
    saved = {**state["config"], "resume": config.resume, "total_steps": config.total_steps}
    differ = {k: (saved.get(k), v) for k, v in asdict(config).items() if saved.get(k) != v}
    if differ or state.get("extension", {}) != extension.settings():
        raise ValueError(f"{config.resume} was trained with other settings (saved, given): "
                         f"{differ}; resume with resume_config(path) or python train.py "
                         "--resume PATH")


def resume_config(path, total_steps=None) -> TrainConfig:
    """The TrainConfig a checkpoint was trained with, set to resume from it (optionally longer)."""
    saved = dict(load_checkpoint(path)["config"])
    unknown = sorted(set(saved) - set(TrainConfig.__dataclass_fields__))
    if unknown:
        raise ValueError(f"{path} was written by an older train.py (settings {unknown} are gone); "
                         "it cannot be resumed, only loaded")
    saved.update(resume=str(path), **({"total_steps": total_steps} if total_steps else {}))
    return TrainConfig(**saved)


class PolicyController:
    """The trained actor's mean as a controller: obs (45,) -> action (1,) in [-1, 1]."""

    def __init__(self, model: ActorCritic):
        self.model = model.eval()

    def __call__(self, obs):
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (rock.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the policy takes "
                             f"({rock.OBS_SIZE},)")
        threads = torch.get_num_threads()
        # one observation: a second thread only spins (48 ms on a busy machine)
        torch.set_num_threads(1)
        try:
            with torch.no_grad():
                return self.model.actor(torch.from_numpy(obs)[None])[0].clamp(-1, 1).numpy()
        finally:
            torch.set_num_threads(threads)


def load_policy(path=SHIPPED_POLICY) -> PolicyController:
    """A controller from a checkpoint or shipped policy; the network is rebuilt from what it
    stores."""
    state = load_checkpoint(path)
    model = ActorCritic(hidden=tuple(state["hidden"]), activation=state["activation"])
    model.load_state_dict(state["model"])
    return PolicyController(model)


def ship(checkpoint, path=SHIPPED_POLICY) -> str:
    """The policy part of a checkpoint (weights, shapes, observation definition, settings), without
    the optimiser and RNG state: what policies/ holds and load_policy reads. Written atomically."""
    state = load_checkpoint(checkpoint)
    keep = ("model", "hidden", "activation", "obs_spec", "obs_history", "config", "extension",
            "iteration", "steps", "elapsed_s")
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    _save_atomic({key: state[key] for key in keep if key in state}, path)
    return path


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


def config_from_args(args: dict) -> TrainConfig:
    """TrainConfig from the flags given; with --resume, the checkpoint's own settings, which a given
    flag may not contradict (total_steps excepted)."""
    if not args.get("resume"):
        return TrainConfig(**args)
    config = resume_config(args["resume"], args.get("total_steps"))
    clash = {k: (v, getattr(config, k)) for k, v in args.items() if getattr(config, k) != v}
    if clash:
        raise SystemExit(f"--resume {args['resume']}: the checkpoint was trained with other "
                         f"settings (given, saved): {clash}; leave those flags out")
    return config


if __name__ == "__main__":
    cli = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_flags(cli, TrainConfig)
    try:
        print(train(config_from_args(vars(cli.parse_args()))))
    except ValueError as error:
        cli.error(str(error))
