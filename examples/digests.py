"""Same-seed digests of what the library computes, to show that a change to the code moved nothing.

    python examples/digests.py > before.json     # then change the code, and:
    python examples/digests.py > after.json && diff before.json after.json

A digest is a SHA-256 prefix over every value a computation produced: the projection controller's
trajectories on both terrains in every command mode (full stick and the stick's range) and with the
firmware's loop; a tiny plain-PPO run's weights and the recipe's with the shipped command's flags;
the shipped policy's rollout on rough ground. Equal digests mean equal bits, on the same machine
with the same CPU kernels (cpu.pin) only: compare two runs on one machine, never with another's.
"""
import contextlib
import hashlib
import json
import sys
import tempfile

if __name__ == "__main__":  # a run starts here: pin the CPU kernels before numpy and torch load
    import cpu; cpu.pin()  # noqa: E702
import numpy as np

import agent
import examples
import recipe
import robot
import rock
import train

RECIPE_FLAGS = ["--gaits", "--keep-fast-gait", "--imitation-coef", "6", "--imitation-start", "0.4",
                "--teacher-ramp-rad", "0.25", "--warm-start-steps", "128"]
TINY = {"num_envs": 4, "steps_per_env": 16, "num_workers": 1, "minibatches": 2, "epochs": 2}


def trajectory(terrain, mode, stick, firmware_loop=False, steps=300, seed=3) -> str:
    """The projection controller for steps from reset(seed), randomised: observations, rewards,
    positions and commands digested (a finished episode resets)."""
    env = rock.RockEnv(params=robot.RockParams(firmware_loop=firmware_loop), terrain=terrain,
                       command_mode=mode, randomize=True, stick_range=stick)
    controller = robot.ProjectionController()
    obs, info = env.reset(seed=seed)
    digest = hashlib.sha256(obs.tobytes())
    for _ in range(steps):
        obs, reward, terminated, truncated, info = env.step(controller(obs))
        for value in (obs, np.float64(reward), np.asarray(info["position"]), info["command"]):
            digest.update(value.tobytes())
        if terminated or truncated:
            obs, info = env.reset()
    env.close()
    return digest.hexdigest()[:16]


def tiny_runs() -> dict:
    """A 3-iteration plain-PPO run and a 5-iteration recipe run (its warm start included): each
    one's final weights digested, and its last iteration's loss parts."""
    out = {}
    with tempfile.TemporaryDirectory() as plain, tempfile.TemporaryDirectory() as teacher, \
            contextlib.redirect_stdout(sys.stderr):
        config = train.TrainConfig(total_steps=64 * 3, run_dir=plain, **TINY)
        result = train.train(config)
        out["train"] = agent.weights_digest(agent.load_policy(result["checkpoint"]).model)[:16]
        out["train_losses"] = result["first_losses"]
        flags = sum(([f"--{k.replace('_', '-')}", str(v)] for k, v in TINY.items()), [])
        config, settings = recipe.parse(RECIPE_FLAGS + flags + [
            "--total-steps", str(128 + 64 * 5), "--run-dir", teacher])
        result = train.train(config, recipe.Recipe(settings, config))
        out["recipe"] = agent.weights_digest(agent.load_policy(result["checkpoint"]).model)[:16]
        out["recipe_losses"] = result["first_losses"]
    return out


def shipped_rollout(steps=300, seed=7) -> str:
    policy, env = agent.load_policy(), rock.RockEnv(terrain="rough", randomize=True)
    obs, _ = env.reset(seed=seed)
    digest = hashlib.sha256()
    for _ in range(steps):
        obs, *_ = env.step(policy(obs))
        digest.update(obs.tobytes())
    env.close()
    return digest.hexdigest()[:16]


def run() -> dict:
    """Every digest, by name."""
    out = {f"{terrain}/{mode}/{stick[0]}": trajectory(terrain, mode, stick)
           for terrain in ("flat", "rough") for mode in ("direction", "waypoints", "tape")
           for stick in ((1.0, 1.0), (robot.STICK_PRECISE, 1.0))}
    out["flat/direction/firmware_loop"] = trajectory("flat", "direction", (1.0, 1.0), True)
    return {**out, **tiny_runs(), "shipped_policy_rollout": shipped_rollout()}


if __name__ == "__main__":
    examples.cli(__doc__, seed=False, outputs=False).parse_args()
    print(json.dumps({"kernels": cpu.kernels(), **run()}, indent=1))
