"""The shipped policy is what the README's training command trains.

The whole run takes about 20 minutes; the test replays its warm start and first PPO iterations
(about two minutes) and compares the weights with the digest the run recorded at that point."""
import dataclasses
import os
import shlex

import agent
import checkpoints
import recipe
import train

README = os.path.join(agent.HERE, "README.md")


def readme_training_command() -> list:
    """The words of the README's `python recipe.py ...` command (continuation lines joined)."""
    lines = open(README).read().splitlines()
    start = next(k for k, line in enumerate(lines) if line.startswith("python recipe.py "))
    words = []
    for line in lines[start:]:
        words += shlex.split(line.rstrip("\\"))
        if not line.endswith("\\"):
            return words
    raise AssertionError("the README's training command does not end")


def with_later_defaults(saved: dict, defaults) -> dict:
    """saved settings, with those added since they were saved at their defaults (the replay test
    shows that the defaults are the code the policy was trained with)."""
    return {**dataclasses.asdict(defaults), **saved}


def test_the_readme_command_is_the_shipped_policys_settings():
    config, recipe_config = recipe.parse(readme_training_command()[2:])
    state = agent.load_checkpoint(agent.SHIPPED_POLICY)
    where = {"run_dir": None}                     # where a run writes is not one of its settings
    assert {**dataclasses.asdict(config), **where} == {
        **with_later_defaults(state["config"], train.TrainConfig()), **where}
    assert dataclasses.asdict(recipe_config) == with_later_defaults(state["extension"],
                                                                    recipe.RecipeConfig())
    assert state["steps"] >= config.total_steps


def test_the_readme_command_replays_the_shipped_runs_first_iterations(tmp_path):
    words = readme_training_command()[2:] + ["--run-dir", str(tmp_path)]
    config, recipe_config = recipe.parse(words)
    result = train.train(config, recipe.Recipe(recipe_config, config),
                         stop_after=checkpoints.EARLY_ITERATIONS)
    replayed = agent.load_checkpoint(result["checkpoint"])["early_digest"]
    assert replayed == agent.load_checkpoint(agent.SHIPPED_POLICY)["early_digest"]
