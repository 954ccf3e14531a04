"""A training recipe on top of plain PPO: the projection controller as a teacher.

    python recipe.py --warm-start-steps 200000 --imitation-coef 1 --run-dir runs/teacher
    python recipe.py --help              # the recipe's settings, then train.py's

Read it as a diff against train.py, which it reaches only through train.Extension:
  * warm_start: the robots are driven by the teacher (plus action noise) for warm_start_steps, and
    the actor is fitted to the teacher's clean actions (behaviour cloning) before PPO starts;
  * minibatch_loss: + imitation_coef x mean (w(s) (clip(actor mean) - teacher action)^2) on the
    rollout's own states (behaviour-regularised PPO, as DAPG does with demonstrations), its weight
    falling linearly to imitation_end by the last iteration; w(s), from each sample's command
    length (the stick), is 1 unless imitation_full_stick < 1 (stick_weights; the warm start
    clones the teacher at every deflection alike); none before imitation_start; with
    keep_fast_gait, full stick's teacher is a frozen copy of the actor taken when it begins;
    with stall_gate_rad_s, the projection teacher is not imitated where it stalls (or, with
    stall_kick, asks for a swing there, weighted stall_weight: docs/RESULTS.md, "The stall");
    and for the first critic_warmup_iterations only the critic learns (the actor keeps its cloning).
The teacher is rock.ProjectionController with its jump from +1 to -1 at an angle error of +-pi made
a ramp teacher_ramp_rad wide: a network that imitates the jump grows a slope so steep that the int8
input step alone moves its action by 0.09 (docs/DESIGN.md).
"""
from dataclasses import asdict, dataclass
import argparse
import copy

import configs  # first: it pins the CPU kernels before numpy and torch load
import numpy as np
import torch

import checkpoints
import rock
import shell
import train


@dataclass
class RecipeConfig:
    """The teacher recipe's settings; all zero is plain PPO."""
    warm_start_steps: int = 0
    """Environment steps driven by the teacher whose actions the actor clones before PPO;
    50k-300k."""
    warm_start_noise: float = 0.3
    """Std of the noise added to the teacher's actions while collecting, so the data covers
    recoveries."""
    imitation_coef: float = 0.0
    """Weight of the imitation term; 0.3-6 keeps the teacher's steering while PPO still moves the
    policy where its advantages are clear (the shipped stick policy: 6). 0: none."""
    imitation_end: float = 1.0
    """The imitation weight at the last iteration as a fraction of imitation_coef (linear); 0-1."""
    imitation_start: float = 0.0
    """The fraction of PPO iterations run before the imitation term begins (plain PPO first, so
    the fast gait is found before the precise one is taught); 0-0.9."""
    imitation_full_stick: float = 1.0
    """A sample's imitation weight at full stick as a fraction of that at rock.STICK_PRECISE
    (linear in the command's length between, robot.gait); 1: the same at every deflection, 0: the
    precise stick imitates, full stick is PPO's alone (the two gaits)."""
    keep_fast_gait: bool = False
    """When the imitation term begins, a frozen copy of the actor (plain PPO's gait, with
    imitation_start > 0) becomes full stick's teacher: the target moves from the projection
    controller's action at the precise stick to the copy's at full stick (linear in robot.gait),
    so the fast gait is kept while the precise one is taught (a resume past that point freezes
    the resumed actor)."""
    teacher_ramp_rad: float = 0.5
    """Width of the ramp that replaces the teacher's jump at an error of +-pi; 0 keeps the jump."""
    stall_gate_rad_s: float = 0.0
    """The teacher is not imitated where it stalls: a shell rolling slower than this (|gyro_w|)
    while the teacher's action is small (|a| < STALL_ACTION) may be at rest with the pendulum on
    its projection angle and the command near the motor axis (docs/RESULTS.md, "The stall"); the
    projection teacher's weight fades linearly to 0 there (stall_gates), leaving PPO to find the
    way out. 0: off; 0.3-2."""
    stall_kick: float = 0.0
    """With stall_gate_rad_s: where the teacher stalls it asks for this action instead (a swing
    of the pendulum that tips the shell off the singularity; the projection action elsewhere,
    blended by stall_gates), rather than not being imitated there. 0: no kick; -1 to 1."""
    stall_weight: float = 1.0
    """With stall_kick: a stalled sample's imitation weight, times that of the others (scaled
    by 1 - stall_gates, and by 1 - gait with keep_fast_gait); 1: the same as theirs."""
    critic_warmup_iterations: int = 0
    """First PPO iterations that train only the critic, so the cloned actor is not moved by the
    advantages of a value function that has not learnt yet; 0 or 10-50 after a warm start."""

    def __post_init__(self):
        shell.check_ranges(self, {
            "warm_start_steps": (0, 1e9), "warm_start_noise": (0.0, 2.0),
            "imitation_coef": (0.0, 100.0),
            "imitation_end": (0.0, 1.0), "imitation_full_stick": (0.0, 1.0),
            "imitation_start": (0.0, 0.9),
            "teacher_ramp_rad": (0.0, np.pi), "critic_warmup_iterations": (0, 1e6),
            "stall_gate_rad_s": (0.0, 24.0), "stall_kick": (-1.0, 1.0),
            "stall_weight": (1.0, 100.0)})
        if self.stall_kick and not self.stall_gate_rad_s:
            raise ValueError(f"stall_kick={self.stall_kick} needs stall_gate_rad_s > 0 (0.3-2)")
        if self.stall_weight != 1.0 and not self.stall_kick:
            raise ValueError(f"stall_weight={self.stall_weight} needs stall_kick != 0 (-1 to 1)")


def projection_actions(obs, ramp_rad=0.0) -> np.ndarray:
    """rock.ProjectionController's action (kd = 0: a pure function of the newest frame) for a batch
    (B, 45). ramp_rad > 0: the jump from +1 to -1 at e = +-pi becomes a ramp over the last ramp_rad
    on each side (|action| <= (pi - |e|) / ramp_rad)."""
    error = rock.projection_error(obs)                                                     # (B,)
    gain = rock.ProjectionController().kp
    action = np.clip(gain * error / rock.ACTION_SCALE_RAD_S, -1.0, 1.0)                    # (B,)
    if ramp_rad > 0:
        action = np.sign(error) * np.minimum(np.abs(action), (np.pi - np.abs(error)) / ramp_rad)
    return action[:, None].astype(np.float32)                                              # (B, 1)


def collect_demonstrations(envs, obs, steps, noise, rng, ramp_rad=0.0):
    """Observations and the teacher's actions on them, executing those actions plus noise."""
    all_obs, all_actions = [], []
    for _ in range(max(1, steps // len(obs))):
        labels = projection_actions(obs, ramp_rad)                                         # (N, 1)
        noisy = labels + noise * rng.standard_normal(labels.shape)
        executed = np.clip(noisy, -1, 1).astype(np.float32)
        (next_obs, *_), _ = envs.step(executed)
        all_obs.append(obs)
        all_actions.append(labels)
        obs = next_obs
    return np.concatenate(all_obs), np.concatenate(all_actions), obs


def behaviour_clone(model, obs, actions, epochs=20, batch=512, lr=1e-3) -> float:
    """Fits the actor's mean (clipped like the deployed policy) to actions by mean squared error."""
    optimizer = torch.optim.Adam(model.actor.parameters(), lr=lr)
    obs, actions = torch.as_tensor(obs), torch.as_tensor(actions)
    for _ in range(epochs):
        for index in torch.randperm(len(obs)).split(batch):
            loss = ((model.mean(obs[index]).clamp(-1, 1) - actions[index]) ** 2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    with torch.no_grad():
        return float(((model.mean(obs).clamp(-1, 1) - actions) ** 2).mean())


def imitation_weight(config: RecipeConfig, iteration: int, iterations: int) -> float:
    """imitation_coef times a linear ramp from 1 at the first iteration (0) to imitation_end at the
    last; 0 before the fraction imitation_start of the iterations."""
    progress = iteration / max(1, iterations - 1)
    if progress < config.imitation_start:
        return 0.0
    return config.imitation_coef * (1.0 - (1.0 - config.imitation_end) * progress)


COMMAND_COLUMNS = [rock.OBS_INDEX["command_x"], rock.OBS_INDEX["command_y"]]
"""The observation's command: the stick vector, whose length chooses the gait."""


def stick_weights(obs, full_stick=1.0) -> np.ndarray:
    """Each sample's imitation weight (B,) from its command's length: 1 at rock.STICK_PRECISE,
    full_stick at STICK_FULL, linear between (exactly 1 everywhere when full_stick = 1)."""
    return (1.0 - (1.0 - full_stick) * rock.gait(obs[:, COMMAND_COLUMNS])).astype(np.float32)


STALL_ACTION = 0.5
"""The teacher's |action| below which a slow shell counts as stalled (stall_gates): at rest at the
singularity the teacher asks for a few hundredths (docs/RESULTS.md, "The stall"); starting from
rest it asks for up to 1."""
GYRO_W = rock.OBS_INDEX["gyro_w_rad_s"]


def stall_gates(obs, teacher, gate_rad_s) -> np.ndarray:
    """Each sample's weight (B,) on the projection teacher: max(|rolling rate| / gate_rad_s,
    |teacher action| / STALL_ACTION) clipped to [0, 1], so 0 for a shell at rest whose teacher
    asks for nothing, 1 wherever it rolls or the teacher asks for a swing (1 with gate_rad_s 0)."""
    if not gate_rad_s:
        return np.ones(len(obs), dtype=np.float32)
    rolling = np.abs(obs[:, GYRO_W] / rock.OBS_SCALES[GYRO_W]) / gate_rad_s             # (B,)
    asked = np.abs(np.asarray(teacher).reshape(-1)) / STALL_ACTION                     # (B,)
    return np.clip(np.maximum(rolling, asked), 0.0, 1.0).astype(np.float32)


class Recipe(train.Extension):
    """The teacher recipe as a train.Extension."""

    def __init__(self, config: RecipeConfig, train_config: train.TrainConfig):
        if config.warm_start_steps >= train_config.total_steps:
            raise ValueError(f"RecipeConfig.warm_start_steps = {config.warm_start_steps} leaves no "
                             f"PPO iteration in total_steps = {train_config.total_steps}")
        self.config, self.value_coef = config, train_config.value_coef
        self.model = self.fast = None            # warm_start gives the model; fast: its copy

    def settings(self) -> dict:
        return asdict(self.config)

    def warm_start(self, model, envs, obs, train_config):
        self.model = model                                # the actor keep_fast_gait copies
        if not self.config.warm_start_steps:
            return obs, 0
        demo_obs, demo_actions, obs = collect_demonstrations(
            envs, obs, self.config.warm_start_steps, self.config.warm_start_noise,
            np.random.default_rng(train_config.seed), self.config.teacher_ramp_rad)
        configs.set_threads("update")
        mse = behaviour_clone(model, demo_obs, demo_actions)
        print(f"warm start: {len(demo_obs)} teacher steps, imitation MSE {mse:.4f}", flush=True)
        return obs, len(demo_obs)

    def minibatch_loss(self, loss, mean, value, batch, iteration, iterations):
        c = self.config
        weight = imitation_weight(c, iteration, iterations)
        if weight:
            obs = batch["obs"].numpy()
            teacher = torch.as_tensor(projection_actions(obs, c.teacher_ramp_rad))       # (B, 1)
            per_sample = stick_weights(obs, c.imitation_full_stick)                       # (B,)
            gait = rock.gait(obs[:, COMMAND_COLUMNS]) if c.keep_fast_gait else 0.0       # (B,)
            if c.stall_gate_rad_s:    # on the projection teacher's share only, not the copy's
                stalls = stall_gates(obs, teacher.numpy(), c.stall_gate_rad_s)            # (B,)
                if c.stall_kick:      # where it stalls the teacher kicks
                    teacher = teacher + torch.as_tensor(1 - stalls)[:, None] * (c.stall_kick
                                                                                 - teacher)
                    per_sample = per_sample * (1 + (c.stall_weight - 1) * (1 - stalls)
                                               * (1 - gait))
                else:                 # where it stalls the teacher is not imitated
                    per_sample = per_sample * (gait + (1 - gait) * stalls)
            per_sample = torch.as_tensor(per_sample, dtype=torch.float32)
            if c.keep_fast_gait:
                if self.fast is None:
                    self.fast = copy.deepcopy(self.model).requires_grad_(False)
                gait = torch.as_tensor(gait, dtype=torch.float32)
                with torch.no_grad():
                    fast = self.fast.mean(batch["obs"]).clamp(-1, 1)                      # (B, 1)
                teacher = teacher + gait[:, None] * (fast - teacher)
            squared = ((mean.clamp(-1, 1) - teacher) ** 2).squeeze(-1)                     # (B,)
            loss = loss + weight * (squared * per_sample).mean()
        if iteration < c.critic_warmup_iterations:  # the critic alone; the actor keeps its cloning
            return self.value_coef * ((value - batch["returns"]) ** 2).mean(), False
        return loss, True


def _parser():
    cli = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    configs.add_config_flags(cli.add_argument_group("recipe"), RecipeConfig)
    configs.add_config_flags(cli.add_argument_group("PPO (train.py)"), train.TrainConfig)
    return cli


def parse(argv=None, cli=None) -> tuple:
    """(TrainConfig, RecipeConfig) of a recipe.py command line (argv: its words after recipe.py);
    with --resume, the checkpoint's settings, which a given flag may not contradict."""
    args = vars((cli or _parser()).parse_args(argv))
    names = set(RecipeConfig.__dataclass_fields__)
    recipe_args = {k: v for k, v in args.items() if k in names}
    config = train.config_from_args({k: v for k, v in args.items() if k not in names})
    if config.resume:
        state = checkpoints.check_resume(config.resume, {}, train.TrainConfig.__dataclass_fields__,
                                         recipe_args)
        recipe_args = state.get("extension", {})
    return config, RecipeConfig(**recipe_args)


def main(argv=None):
    cli = _parser()
    try:
        config, recipe_config = parse(argv, cli)
        return train.train(config, Recipe(recipe_config, config))
    except ValueError as error:
        cli.error(str(error))


if __name__ == "__main__":
    print(main())
