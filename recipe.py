"""A training recipe on top of plain PPO: the projection controller as a teacher.

    python recipe.py --warm-start-steps 200000 --imitation-coef 1 --run-dir runs/teacher
    python recipe.py --help              # the recipe's settings, then train.py's

A diff against train.py through train.Extension: behaviour cloning before PPO, then imitation_coef x
mean(w(s) (clip(actor mean) - teacher)^2) in its loss (behaviour-regularised PPO, like DAPG). The
teacher's jump at +-pi is a ramp: imitating the jump grows a slope too steep for int8 inputs
(docs/DESIGN.md, docs/concepts/the_stick.md). A resume extended by a larger total_steps starts an
imitation not yet begun at the same fraction of its new length; one that has begun goes on."""
from dataclasses import asdict, dataclass
import argparse
import copy
import sys

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np
import torch

import agent
import cpu
import robot
import shell
import train


@dataclass
class RecipeConfig:
    """The teacher recipe's settings; all zero is plain PPO."""
    warm_start_steps: int = 0
    """Steps the teacher drives, whose actions the actor clones before PPO; 50k-300k."""
    warm_start_noise: float = 0.3
    """Std of noise on the teacher's actions while collecting, so the data shows recoveries."""
    imitation_coef: float = 0.0
    """Imitation term weight (0: none); 0.3-6 keeps the teacher's steering yet lets PPO learn."""
    imitation_start: float = 0.0
    """Fraction of PPO iterations before imitation begins (plain PPO finds the fast gait); 0-0.9."""
    imitation_full_stick: float = 1.0
    """Full stick's imitation weight over robot.STICK_PRECISE's; 0-1 (0: full stick is PPO's)."""
    keep_fast_gait: bool = False
    """From imitation's start, full stick's teacher is a frozen copy of the actor (fast gait)."""
    teacher_ramp_rad: float = 0.5
    """Width of the ramp that replaces the teacher's jump at an error of +-pi; 0 keeps the jump."""

    def __post_init__(self):
        shell.check_ranges(self, {"warm_start_steps": (0, 1e9), "warm_start_noise": (0.0, 2.0),
                                 "imitation_coef": (0.0, 100.0), "imitation_full_stick": (0.0, 1.0),
                                 "imitation_start": (0.0, 0.9), "teacher_ramp_rad": (0.0, np.pi)})


def teacher_actions(obs, ramp_rad=0.0) -> np.ndarray:
    """The teacher's actions (B, 1) for observations (B, 45): projection_law of the angle error."""
    gain = robot.ProjectionController().kp
    error = robot.projection_error(obs)                                                    # (B,)
    return robot.projection_law(error, kp=gain, ramp_rad=ramp_rad)[:, None].astype(np.float32)


def collect_demonstrations(envs, obs, steps, noise, rng, ramp_rad=0.0):
    """Observations and the teacher's actions on them, executing those actions plus noise."""
    all_obs, all_actions = [], []
    for _ in range(max(1, steps // len(obs))):
        labels = teacher_actions(obs, ramp_rad)                                            # (N, 1)
        noisy = labels + noise * rng.standard_normal(labels.shape)
        executed = np.clip(noisy, -1, 1).astype(np.float32)
        all_obs.append(obs)
        all_actions.append(labels)
        obs = envs.step(executed).obs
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


def imitation_weight(config: RecipeConfig, iteration: int, iterations: int,
                     started: bool = False) -> float:
    """imitation_coef from the fraction imitation_start of iterations on (or once begun), else 0."""
    if not started and iteration / max(1, iterations - 1) < config.imitation_start:
        return 0.0
    return config.imitation_coef


COMMAND_COLUMNS = [robot.OBS_INDEX["command_x"], robot.OBS_INDEX["command_y"]]  # the stick vector


def stick_weights(obs, full_stick=1.0) -> np.ndarray:
    """Imitation weights (B,): 1 at robot.STICK_PRECISE to full_stick at STICK_FULL, linear."""
    return (1.0 - (1.0 - full_stick) * robot.gait(obs[:, COMMAND_COLUMNS])).astype(np.float32)


class Recipe(train.Extension):
    """The teacher recipe as a train.Extension; checkpoints keep started_at and the frozen copy."""

    def __init__(self, config: RecipeConfig, train_config: train.TrainConfig):
        if config.warm_start_steps >= train_config.total_steps:
            raise ValueError(f"RecipeConfig.warm_start_steps = {config.warm_start_steps} leaves no "
                             f"PPO iteration in total_steps = {train_config.total_steps}")
        self.config = config
        self.fast = None             # keep_fast_gait: the frozen copy of the actor (full stick)
        self.started_at = None       # the iteration the imitation began at

    def settings(self) -> dict:
        return asdict(self.config)

    def state_dict(self) -> dict:
        return {"started_at": self.started_at,
                "fast_actor": None if self.fast is None else self.fast.actor.state_dict()}

    def load_state_dict(self, state, model):
        self.started_at = state.get("started_at")
        if state.get("fast_actor") is not None:
            self.fast = copy.deepcopy(model).requires_grad_(False)
            self.fast.actor.load_state_dict(state["fast_actor"])

    def warm_start(self, model, envs, obs, train_config):
        if not self.config.warm_start_steps:
            return obs, 0
        demo_obs, demo_actions, obs = collect_demonstrations(
            envs, obs, self.config.warm_start_steps, self.config.warm_start_noise,
            np.random.default_rng(train_config.seed), self.config.teacher_ramp_rad)
        cpu.set_threads("update")
        mse = behaviour_clone(model, demo_obs, demo_actions)
        print(f"warm start: {len(demo_obs)} teacher steps, imitation MSE {mse:.4f}", flush=True)
        return obs, len(demo_obs)

    def minibatch_loss(self, model, loss, mean, batch, iteration, iterations):
        c = self.config
        weight = imitation_weight(c, iteration, iterations, self.started_at is not None)
        if not weight:
            return loss
        if self.started_at is None:
            self.started_at = iteration
        obs = batch["obs"].numpy()
        teacher = torch.as_tensor(teacher_actions(obs, c.teacher_ramp_rad))              # (B, 1)
        per_sample = torch.as_tensor(stick_weights(obs, c.imitation_full_stick),
                                     dtype=torch.float32)                                  # (B,)
        if c.keep_fast_gait:         # full stick's teacher: the actor as the imitation began
            if self.fast is None:
                self.fast = copy.deepcopy(model).requires_grad_(False)
            gait = torch.as_tensor(robot.gait(obs[:, COMMAND_COLUMNS]), dtype=torch.float32)
            with torch.no_grad():
                fast = self.fast.mean(batch["obs"]).clamp(-1, 1)                          # (B, 1)
            teacher = teacher + gait[:, None] * (fast - teacher)
        squared = ((mean.clamp(-1, 1) - teacher) ** 2).squeeze(-1)                         # (B,)
        return loss + weight * (squared * per_sample).mean()


def _parser():
    cli = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                  formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    train.add_config_flags(cli.add_argument_group("recipe"), RecipeConfig)
    train.add_config_flags(cli.add_argument_group("PPO (train.py)"), train.TrainConfig)
    return cli


def parse(argv=None, cli=None) -> tuple:
    """(TrainConfig, RecipeConfig) from recipe.py's argv, or with --resume the checkpoint's."""
    args = vars((cli or _parser()).parse_args(argv))
    names = set(RecipeConfig.__dataclass_fields__)
    recipe_args = {k: v for k, v in args.items() if k in names}
    config = train.config_from_args({k: v for k, v in args.items() if k not in names})
    if config.resume:                # config_from_args checked the PPO settings and the steps
        state = agent.check_resume(config.resume, {}, train.TrainConfig.__dataclass_fields__,
                                   recipe_args)
        recipe_args = state.get("extension", {})
        gone = sorted(set(recipe_args) - names)
        if gone:
            raise ValueError(f"{config.resume} was written by an older recipe.py (settings {gone} "
                             "are gone); it cannot be resumed, only loaded")
    return config, RecipeConfig(**recipe_args)


def main(argv=None):
    cli = _parser()
    try:
        config, recipe_config = parse(argv, cli)
        return train.train(config, Recipe(recipe_config, config))
    except ValueError as error:
        cli.error(str(error))


if __name__ == "__main__":
    result = main()
    print(result)
    sys.exit(train.exit_status(result))
