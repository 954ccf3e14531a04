"""PPO from scratch in plain PyTorch, training the paper's [512, 256, 128] policy for RockEnv.

    python train.py --total-steps 600000 --run-dir runs/ppo       # Ctrl-C, then --resume to go on
    python train.py --help                                         # every setting, with its range

One iteration (after rsl_rl): act in num_envs robots for steps_per_env steps, compute GAE returns,
then epochs x minibatches of clipped-surrogate updates, the learning rate following a KL target. A
recipe adds to PPO through one seam, Extension; every --flag and its help come from TrainConfig.
"""
from dataclasses import dataclass, fields
import argparse
import ast
import inspect
import math
import signal
import sys
import time

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import torch

import agent
import cpu
import parallel
import robot
import shell


@dataclass
class TrainConfig:
    """PPO for RockEnv; the defaults are the authors' settings where the paper gives them."""
    total_steps: int = 1_050_000
    """Environment steps in all: 0.5-5 million on a laptop (the authors: 52-180 million, GPU)."""
    num_envs: int = 32
    """Robots simulated in parallel; 16-64. More: steadier gradients, fewer updates per step."""
    num_workers: int = 2
    """Simulation processes; one per free core."""
    steps_per_env: int = 64
    """Rollout length per robot per iteration (authors: 64); 32-128."""
    terrains: str = "rough,flat"
    """Comma-separated terrains ("rough", "flat"), given to the robots in turn."""
    command_modes: str = "direction"
    """Comma-separated command modes, in turn: "direction" (authors'), "waypoints" or "tape"."""
    coast: bool = True
    """Force the action to 0 for 100 of every 400 steps, as the authors trained."""
    gaits: bool = False
    """Each command's length (the stick) drawn from robot.STICK_PRECISE to 1; see the_stick.md."""
    randomize: bool = True
    """Domain randomisation (friction, masses, centres of mass, velocity-loop gain)."""
    reward: str = ""
    """Reward weights to change, "name=value,..." over robot.REWARD_WEIGHTS; "" keeps them all."""
    drop_inputs: str = ""
    """Inputs the networks never see, "name,...": robot.OBS_SPEC names (in every frame) or
    "history" (the two older frames); see observation_design.md. "" drops none."""
    learning_rate: float = 1e-3
    """Initial Adam step size; 1e-4..3e-3. The KL rule adapts it."""
    desired_kl: float = 0.01
    """KL target per minibatch for the adaptive learning rate (authors: 0.01); 0 keeps it fixed."""
    gamma: float = 0.995
    """Discount per 12 ms step: 0.995 looks about 2.4 s ahead; 0.99-0.998."""
    gae_lambda: float = 0.9
    """GAE lambda (authors: 0.9); 0.9-0.97 trades bias for variance (0 and 1: exercise 13)."""
    clip: float = 0.2
    """PPO ratio clip: how far one update may move a sample's probability ratio from 1; 0.1-0.3."""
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
    """Iterations between checkpoints; one is also written at the end and on Ctrl-C or SIGTERM."""
    resume: str = ""
    """A checkpoint to go on from with its own settings; only total_steps may change (to extend)."""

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
                              ("command_modes", ("direction", "waypoints", "tape"))):
            bad = [item for item in getattr(self, name).split(",") if item not in allowed]
            if bad:
                raise ValueError(f"TrainConfig.{name} = {getattr(self, name)!r}: {bad} not in "
                                 f"{allowed}")
        if self.activation not in agent.ACTIVATIONS:
            raise ValueError(f"TrainConfig.activation = {self.activation!r} is not one of "
                             f"{sorted(agent.ACTIVATIONS)}")
        agent.hidden_sizes(self.hidden)
        reward_weights(self.reward)
        agent.dropped_inputs(self.drop_inputs)


def reward_weights(text: str) -> dict:
    """robot.REWARD_WEIGHTS with the "name=value,..." overrides of text (TrainConfig.reward)."""
    weights = dict(robot.REWARD_WEIGHTS)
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


def compute_gae(rewards, values, next_values, terminated, truncated, gamma, lam):
    """Advantages and returns (T, N); next_values[t] = V(s_{t+1}), the cut-off state's if truncated:
        delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)
        A_t     = delta_t + gamma lam (1 - d_t) A_{t+1}        (d_t = terminated_t or truncated_t)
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


def ppo_loss(mean, log_std, value, actions, old_log_prob, advantages, returns, acted, clip,
             value_coef, entropy_coef):
    """(loss, parts): clipped surrogate over acted samples, value error over all, entropy bonus."""
    ratio = torch.exp(gaussian_log_prob(actions, mean, log_std) - old_log_prob)          # (B,)
    clipped = torch.min(ratio * advantages, ratio.clamp(1 - clip, 1 + clip) * advantages)  # ex. 13
    share = acted / acted.sum().clamp(min=1.0)  # (B,): acted only; a coasting 0 earns no credit
    surrogate = -(clipped * share).sum()
    # every sample, coasting ones too: they still show what a state is worth
    value_loss = ((value - returns) ** 2).mean()  # unclipped: Engstrom 2020, Andrychowicz 2021
    entropy = (0.5 + 0.5 * math.log(2 * math.pi) + log_std).sum()
    loss = surrogate + value_coef * value_loss - entropy_coef * entropy
    with torch.no_grad():
        clip_fraction = (((ratio - 1).abs() > clip).float() * share).sum()
    return loss, {"policy_loss": surrogate.item(), "value_loss": value_loss.item(),
                  "entropy": entropy.item(), "clip_fraction": clip_fraction.item()}


class Extension:
    """The seam through which a recipe adds to PPO; this base is plain PPO. warm_start runs before
    a fresh run's first iteration and returns (obs, steps used); minibatch_loss returns the loss to
    minimise; a checkpoint keeps settings() and state_dict(), which load_state_dict() puts back."""
    def warm_start(self, model, envs, obs, config) -> tuple: return obs, 0
    def minibatch_loss(self, model, loss, mean, batch, iteration, iterations): return loss
    def settings(self) -> dict: return {}
    def state_dict(self) -> dict: return {}
    def load_state_dict(self, state: dict, model): pass


def robot_specs(config: TrainConfig, seed_offset: int = 0) -> list:
    """Each robot's (RockEnv kwargs, seed): terrains, modes in turn; seed + 1000 i + seed_offset."""
    terrains, modes = config.terrains.split(","), config.command_modes.split(",")
    low = robot.STICK_PRECISE if config.gaits else 1.0             # the stick's range: [low, 1]
    return [({"terrain": terrains[i % len(terrains)], "command_mode": modes[i % len(modes)],
              "randomize": config.randomize, "reward_weights": reward_weights(config.reward),
              "stick_range": (low, 1.0), **({} if config.coast else {"coast_steps": 0})},
             config.seed + 1000 * i + seed_offset) for i in range(config.num_envs)]


def collect_rollout(model, envs, obs, steps):
    """steps x num_envs transitions: ((T, N) arrays, next obs, the finished episodes' returns)."""
    cpu.set_threads("rollout")
    buf = {k: np.zeros((steps, len(obs)), np.float32) for k in ("rewards", "values",
           "next_values", "terminated", "truncated", "log_prob", "along", "acted")}  # (T, N) each
    buf["obs"] = np.zeros((steps, *obs.shape), np.float32)                            # (T, N, 45)
    buf["actions"] = np.zeros((steps, len(obs), 1), np.float32)
    finished_returns = []
    with torch.no_grad():
        for t in range(steps):
            mean, value = model(torch.as_tensor(obs))                                # (N, 1), (N,)
            action = mean + model.log_std.exp() * torch.randn_like(mean)              # (N, 1)
            step = envs.step(action.numpy())
            finished_returns += step.finished_returns
            buf["obs"][t], buf["actions"][t], buf["values"][t] = obs, action.numpy(), value.numpy()
            buf["log_prob"][t] = gaussian_log_prob(action, mean, model.log_std).numpy()
            buf["rewards"][t], buf["along"][t] = step.reward, step.along
            buf["acted"][t] = ~step.coasting
            buf["terminated"][t], buf["truncated"][t] = step.terminated, step.truncated
            # Critical: bootstrap a cut-off episode from the value of the state it was cut off in.
            if step.truncated.any():
                final = torch.as_tensor(step.final_obs)
                buf["next_values"][t] = model.critic(final).squeeze(-1).numpy()
            obs = step.obs
        ended = np.maximum(buf["terminated"], buf["truncated"]) > 0
        last = model.critic(torch.as_tensor(obs)).squeeze(-1).numpy()[None]
        following = np.concatenate([buf["values"][1:], last])  # V(s_{t+1}) unless an episode ended
        buf["next_values"] = np.where(ended, buf["next_values"], following)
    return buf, obs, finished_returns


def explained_variance(values, returns) -> float:
    """1 - Var(returns - values) / Var(returns): 1 for a perfect critic, 0 for a mean, < 0 worse."""
    spread = np.var(returns)
    return float(1 - np.var(returns - values) / spread) if spread > 0 else float("nan")


def update(model, optimizer, buf, config, extension, iteration, iterations, lr) -> tuple:
    """epochs x minibatches of PPO updates on one rollout; returns (mean loss parts, new lr)."""
    cpu.set_threads("update")
    T, N = buf["rewards"].shape
    advantages, returns = compute_gae(buf["rewards"], buf["values"], buf["next_values"],
                                      buf["terminated"], buf["truncated"], config.gamma,
                                      config.gae_lambda)
    flat = {"obs": buf["obs"], "actions": buf["actions"], "log_prob": buf["log_prob"],
            "advantages": advantages, "returns": returns, "acted": buf["acted"]}
    b = {k: torch.as_tensor(v.reshape(T * N, *v.shape[2:])) for k, v in flat.items()}  # t N + i
    acting = b["advantages"][b["acted"] > 0]               # normalised over the samples that acted
    if len(acting) > 1:                              # ex. 13: False leaves them unnormalised
        b["advantages"] = (b["advantages"] - acting.mean()) / (acting.std() + 1e-8)
    with torch.no_grad():
        old_mean, old_std = model.mean(b["obs"]), model.log_std.exp().detach().clone()
    parts_sum, count = {}, 0
    for _ in range(config.epochs):
        # tensor_split gives exactly `minibatches` parts (chunk may give fewer), every sample once
        for index in torch.randperm(T * N).tensor_split(config.minibatches):
            mb = {k: v[index] for k, v in b.items()}
            mean, value = model(mb["obs"])
            loss, parts = ppo_loss(mean, model.log_std, value, mb["actions"], mb["log_prob"],
                                   mb["advantages"], mb["returns"], mb["acted"], config.clip,
                                   config.value_coef, config.entropy_coef)
            loss = extension.minibatch_loss(model, loss, mean, mb, iteration, iterations)
            # closed-form Gaussian KL from the rollout's policy over acted samples; rsl_rl's lr rule
            with torch.no_grad():
                std = model.log_std.exp()
                each = (torch.log(std / old_std) + (old_std ** 2 + (old_mean[index] - mean) ** 2)
                        / (2 * std ** 2) - 0.5).sum(-1)
                parts["kl"] = float((each * mb["acted"]).sum() / mb["acted"].sum().clamp(min=1))
            if config.desired_kl > 0:
                if parts["kl"] > 2 * config.desired_kl:
                    lr = max(1e-5, lr / 1.5)
                elif 0 < parts["kl"] < config.desired_kl / 2:
                    lr = min(1e-2, lr * 1.5)
                for group in optimizer.param_groups:
                    group["lr"] = lr
            optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(model.parameters(), config.max_grad_norm)
            optimizer.step()
            count += 1
            for key, part in parts.items():
                parts_sum[key] = parts_sum.get(key, 0.0) + part
    parts = {key: total / count for key, total in parts_sum.items()}
    parts["explained_variance"] = explained_variance(buf["values"], returns)
    return parts, lr


PROGRESS = ("columns: iteration/of | environment steps | steps/s overall (rollout alone) | mean\n"
            "return of the last 50 finished episodes (nan until one ends) | mean velocity along\n"
            "the command in the rollout | action std | learning rate | KL of the update from the\n"
            "rollout's policy | clip fraction | the critic's explained variance | time left")


def train(config: TrainConfig, extension: Extension | None = None, stop_after: int = 0) -> dict:
    """Trains, printing a line per iteration; returns a summary. stop_after > 0: that many only."""
    extension = extension or Extension()
    agent.seed_all(config.seed)                   # everything seeded in one place
    model = agent.ActorCritic(hidden=agent.hidden_sizes(config.hidden), init_std=config.init_std,
                              activation=config.activation,
                              dropped=agent.dropped_inputs(config.drop_inputs))
    optimizer = torch.optim.Adam(model.parameters(), lr=config.learning_rate)
    run = agent.Run(config, extension, model, optimizer)             # or resumes one
    batch = config.num_envs * config.steps_per_env
    returns_seen, parts, envs = [], {}, None
    try:
        with run:
            # a resumed run's robots start new episodes, seeded apart from the first ones
            envs = parallel.VecRock(robot_specs(config, run.iteration), config.num_workers)
            obs = envs.observations()
            if run.iteration == 0:
                obs, warm_steps = extension.warm_start(model, envs, obs, config)
                run.steps += warm_steps
            iterations = run.iteration + math.ceil(max(0, config.total_steps - run.steps) / batch)
            print(PROGRESS, flush=True)
            while run.iteration < (min(iterations, stop_after) if stop_after else iterations):
                t0 = time.time()
                buf, obs, finished = collect_rollout(model, envs, obs, config.steps_per_env)
                t_sim = time.time() - t0
                returns_seen = (returns_seen + finished)[-50:]
                parts, run.lr = update(model, optimizer, buf, config, extension, run.iteration,
                                       iterations, run.lr)
                run.iteration += 1
                run.steps += batch
                dt = time.time() - t0
                mean_return = float(np.mean(returns_seen)) if returns_seen else float("nan")
                along, std = float(buf["along"].mean()), model.log_std.exp().item()
                print(f"it {run.iteration:4d}/{iterations} | steps {run.steps:9d} | "
                      f"{batch / dt:6.0f} steps/s (sim {batch / t_sim:6.0f}) | return "
                      f"{mean_return:7.2f} | v.d {along:+.3f} m/s | std {std:.2f} | lr "
                      f"{run.lr:.1e} | kl {parts['kl']:.4f} | clip {parts['clip_fraction']:.2f} | "
                      f"ev {parts['explained_variance']:+.2f} | left "
                      f"{(iterations - run.iteration) * dt / 60:5.1f} min", flush=True)
                run.log({"iteration": run.iteration, "steps": run.steps, "steps_per_s":
                         round(batch / dt), "sim_steps_per_s": round(batch / t_sim), "mean_return":
                         round(mean_return, 4), "velocity_along_m_s": round(along, 4),
                         **{k: round(v, 6) for k, v in parts.items()}, "lr": run.lr,
                         "std": round(std, 4), "elapsed_s": round(run.elapsed_s(), 1)})
                if not all(math.isfinite(v) for k, v in {**parts, "std": std}.items()
                           if k != "explained_variance"):
                    raise FloatingPointError(f"iteration {run.iteration}: the loss is not finite "
                                             f"({parts}); lower learning_rate or entropy_coef")
                if run.iteration % config.checkpoint_every == 0 or run.stop_signal:
                    run.save()
                if run.stop_signal:
                    print(f"stopped: checkpoint at iteration {run.iteration} in {run.checkpoint};"
                          f" go on with --resume {run.checkpoint}", flush=True)
                    break
            else:
                run.save()
    finally:
        if envs is not None:
            envs.close()
    return {"checkpoint": run.checkpoint, "log": run.log_path, "iteration": run.iteration,
            "steps": run.steps, "elapsed_s": run.elapsed_s(), "first_losses": parts,
            "stopped_by": run.stop_signal}


def exit_status(result: dict) -> int:
    """0 if finished, 128 + the signal's number if stopped (as a shell reports), so `&&` stops."""
    return 128 + signal.Signals[result["stopped_by"]] if result["stopped_by"] else 0


def resume_config(path, total_steps=None, given: dict | None = None) -> TrainConfig:
    """The checkpoint's TrainConfig to resume it (larger total_steps: longer); flags must agree."""
    given = {**(given or {}), **({"total_steps": total_steps} if total_steps else {})}
    state = agent.check_resume(path, given, TrainConfig.__dataclass_fields__)
    total = given.get("total_steps") or state["config"]["total_steps"]
    if state["steps"] >= total:
        raise ValueError(f"{path} has already trained {state['steps']} steps: give a total_steps "
                         f"above that to go on (it is {total})")
    return TrainConfig(**{**state["config"], "resume": str(path), "total_steps": total})


def config_from_args(args: dict) -> TrainConfig:
    """TrainConfig from the flags given, or with --resume the checkpoint's (resume_config)."""
    resume = args.get("resume")
    return resume_config(resume, args.get("total_steps"), args) if resume else TrainConfig(**args)


def field_docs(cls) -> dict:
    """The docstring under each field of a dataclass (read from the source: help and code agree)."""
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


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                     formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    add_config_flags(parser, TrainConfig)
    try:
        result = train(config_from_args(vars(parser.parse_args())))
    except ValueError as error:
        parser.error(str(error))
    print(result)
    sys.exit(exit_status(result))
