"""The shipped policy is what the README's training command trains.

The whole run takes about 27 minutes; the tests replay its first PPO iterations (seconds) and
compare the weights with the digest the run recorded at that point where the CPU kernels are the
ones it was trained with (cpu.kernels), and its first iteration's figures with the shipped
log's within a measured tolerance everywhere."""
import csv
import dataclasses
import os
import shlex

import pytest

import agent
import cpu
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


REMOVED_SETTINGS = {"imitation_end": 1.0, "critic_warmup_iterations": 0}
"""Recipe settings deleted since, at the values that made them no-ops (a constant imitation weight,
no critic-only iterations): a policy trained before the deletion records them at these."""


def test_the_readme_command_is_the_shipped_policys_settings():
    config, recipe_config = recipe.parse(readme_training_command()[2:])
    state = agent.load_checkpoint(agent.SHIPPED_POLICY)
    where = {"run_dir": None}                     # where a run writes is not one of its settings
    assert {**dataclasses.asdict(config), **where} == {
        **with_later_defaults(state["config"], train.TrainConfig()), **where}
    saved = dict(state["extension"])
    for name, value in REMOVED_SETTINGS.items():
        assert saved.pop(name, value) == value, name      # absent: trained after the deletion
    assert dataclasses.asdict(recipe_config) == with_later_defaults(saved, recipe.RecipeConfig())
    assert state["steps"] >= config.total_steps


REPLAY_TOLERANCE = {"velocity_along_m_s": 0.01, "explained_variance": 0.005}
"""Where the kernels differ from those the shipped run was trained with, the replay's first rollout
may differ from the shipped log's by at most this much (the velocity along the command, m/s; the
untrained critic's explained variance on it). Both come from the first rollout of the seeded
initial network, before any update: under cpu.SECOND_KERNELS they agreed to every printed
digit (-0.0366 m/s, 0.001412). The update's own figures do not carry over: the KL-adaptive
learning rate steps on a comparison with the target that the last bits decide (iteration 1's rate
ended at 2.0e-4 pinned, 2.25e-3 under the second kernels; its mean value loss 5.81 against 9.28);
docs/RESULTS.md, "What replays bit for bit"."""


@pytest.fixture(scope="module")
def replay(tmp_path_factory):
    """The README command's warm start and first EARLY_ITERATIONS iterations, replayed once."""
    run_dir = tmp_path_factory.mktemp("replay")
    config, recipe_config = recipe.parse(readme_training_command()[2:] + ["--run-dir",
                                                                          str(run_dir)])
    result = train.train(config, recipe.Recipe(recipe_config, config),
                         stop_after=agent.EARLY_ITERATIONS)
    rows = list(csv.DictReader(open(result["log"])))
    return agent.load_checkpoint(result["checkpoint"]), rows


def shipped_log() -> list:
    return list(csv.DictReader(open(agent.SHIPPED_POLICY.replace(".pt", "_log.csv"))))


@pytest.mark.slow
def test_the_replay_is_bit_for_bit_where_the_kernels_are_the_shipped_runs(replay):
    state, _ = replay
    shipped = agent.load_checkpoint(agent.SHIPPED_POLICY)
    here, there = cpu.kernels(), shipped.get("early_kernels")
    if here != there:
        pytest.skip(f"the shipped run was trained with the kernels {there}, these are {here}: "
                    "bit for bit holds only on the same (test_..._within_tolerance checks here)")
    assert state["early_digest"] == shipped["early_digest"]


@pytest.mark.slow
def test_the_replays_first_iteration_agrees_with_the_shipped_log_within_tolerance(replay):
    _, rows = replay
    mine, theirs = rows[0], shipped_log()[0]
    shown = ("velocity_along_m_s", "explained_variance", "lr", "value_loss")
    print(f"replayed under {cpu.kernels()}, then shipped:")
    for name, log in (("replay", rows), ("shipped", shipped_log())):
        for row in log[:2]:
            print(name, row["iteration"], {key: row[key] for key in shown})
    assert mine["steps"] == theirs["steps"]
    for key, tolerance in REPLAY_TOLERANCE.items():
        values = [float(row[key]) for row in (mine, theirs)]
        assert abs(values[0] - values[1]) <= tolerance, (key, values)
