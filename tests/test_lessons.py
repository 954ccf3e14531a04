"""The policies committed for the lessons (policies/lessons/): each holds the settings of the
command its README gives, loads, and stays within the size the course allows."""
import argparse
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
    sizes = [os.path.getsize(os.path.join(LESSONS, f)) for f in os.listdir(LESSONS)]
    assert max(sizes) <= 2e6 and sum(sizes) <= 20e6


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
