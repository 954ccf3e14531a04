"""The policies committed for the lessons (policies/lessons/): each holds the settings of the
command its README gives, loads, and stays within the size the course allows."""
import argparse
import csv
import dataclasses
import os
import re
import shlex

import numpy as np
import pytest

import agent
import robot
import train

LESSONS = os.path.join(agent.HERE, "policies", "lessons")


def commands() -> dict:
    """file name -> the words of its `python train.py ...` command, from the lessons' README."""
    rows = re.findall(r"^\| `(\w+\.pt)` \| `(python train\.py [^`]*)` \|",
                      open(os.path.join(LESSONS, "README.md")).read(), re.M)
    return {name: shlex.split(command) for name, command in rows}


def test_the_readme_names_every_lesson_file_and_each_is_small():
    files = sorted(f for f in os.listdir(LESSONS) if f.endswith(".pt"))
    assert files == sorted(commands()) and len(files) == 5
    sizes = [os.path.getsize(os.path.join(folder, f)) for folder, _, names in os.walk(LESSONS)
             for f in names]
    assert max(sizes) <= 2e6 and sum(sizes) <= 20e6


def test_exercise_13s_ten_logs_are_there_each_of_300k_steps():
    folder = os.path.join(LESSONS, "break_ppo")
    names = sorted(f"{run}_s{seed}_log.csv" for run in ("base", "lam0", "lam1", "noclip", "nonorm")
                   for seed in (0, 1))
    assert sorted(os.listdir(folder)) == names
    for name in names:
        rows = list(csv.DictReader(open(os.path.join(folder, name))))
        assert rows[0]["iteration"] == "1" and int(rows[-1]["steps"]) >= 300_000, name


@pytest.mark.parametrize("name", sorted(commands()))
def test_each_lesson_file_holds_its_commands_settings(name):
    parser = argparse.ArgumentParser()
    train.add_config_flags(parser, train.TrainConfig)
    given = train.TrainConfig(**vars(parser.parse_args(commands()[name][2:])))
    state = agent.load_checkpoint(os.path.join(LESSONS, name))
    saved = {**dataclasses.asdict(train.TrainConfig()), **state["config"]}   # later fields: default
    where = {"run_dir": None}
    assert {**dataclasses.asdict(given), **where} == {**saved, **where}
    assert state["steps"] >= given.total_steps
    assert os.path.exists(os.path.join(LESSONS, name.replace(".pt", "_log.csv")))
    policy = agent.load_policy(os.path.join(LESSONS, name))   # refuses weights that use a dropped
    assert policy.model.dropped == tuple(filter(None, given.drop_inputs.split(",")))
    assert -1 <= policy(np.zeros(robot.OBS_SIZE, np.float32))[0] <= 1
