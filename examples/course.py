# %% [markdown]
# # ROCK end to end, as notebook cells
# Runs as a script (`python examples/course.py`) or opens as a notebook in Jupyter or VS Code
# (the `# %%` cells). Shell -> robot -> projection controller -> PPO -> int8 -> TFLite Micro ->
# firmware files, in about 4 minutes on two cores (3.5 measured). Everything goes into a temporary
# folder.

# %%
import os
import tempfile

import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
import numpy as np

import deploy
import rock
import shell
import agent
import train
from examples import compare, rectangle

SMALL = os.environ.get("ROCK_COURSE_SMALL") == "1"       # the test's quick version
WORK = tempfile.mkdtemp(prefix="rock_course_")
print("writing into", WORK)

# %% [markdown]
# ## 1. The shell: two bulged and dented hemispheres, and how much it tilts as it rolls

# %%
mesh = shell.make_shell(shell.ShellParams(bulge=0.15, dent=0.15))
profile = shell.rolling_profile(mesh, n=36 if SMALL else 180)
print(f"{len(mesh.vertices)} vertices; the motor axis tilts {profile['tilt_deg'].min():+.1f} .. "
      f"{profile['tilt_deg'].max():+.1f} deg over one turn")

# %% [markdown]
# ## 2. The robot, driven by the paper's projection controller (eq. 1-2)

# %%
env = rock.RockEnv(terrain="flat", coast_steps=0)
obs, info = env.reset(seed=0)
controller = rock.ProjectionController()
for _ in range(100):
    obs, reward, terminated, truncated, info = env.step(controller(obs))
env.close()
print("after 1.2 s:", info["position"].round(3), "reward terms", info["reward_terms"])
lap = rectangle.run(controller, seed=0, plot=False, time_limit_s=30 if SMALL else 300)
print(f"rectangle: completed {lap['completed']} in {lap['time_s']} s")

# %% [markdown]
# ## 3. A small PPO run (189 s measured here; the SMALL version takes seconds)

# %%
config = train.TrainConfig(total_steps=4 * 16 * 2 if SMALL else 260_000,
                           num_envs=4 if SMALL else 32, steps_per_env=16 if SMALL else 64,
                           run_dir=os.path.join(WORK, "ppo"))
result = train.train(config)
policy = agent.load_policy(result["checkpoint"])
score = compare.evaluate_tracking(policy, episodes=2 if SMALL else 10, terrain="flat")
print(f"trained {result['steps']} steps in {result['elapsed_s']:.0f} s; v.d on flat ground "
      f"{score['velocity_along_m_s']:.3f} m/s")

# %% [markdown]
# ## 4. int8: export, run in TFLite Micro, compare with the float policy

# %%
calibration = deploy.rollout_observations(policy, episodes=1 if SMALL else 4, seed=20_000)
held_out = deploy.rollout_observations(policy, episodes=1 if SMALL else 2, seed=30_000)
model_bytes = deploy.export_int8(policy, calibration)
int8 = deploy.Int8Policy(model_bytes)
errors = deploy.action_errors(policy, int8, held_out[:200] if SMALL else held_out)
print(f"{len(model_bytes)} bytes; |int8 - float| mean {errors['mean_abs_error']:.4f}, max "
      f"{errors['max_abs_error']:.4f}")

# %% [markdown]
# ## 5. The firmware's generated files (the model as a C array, the config header)

# %%
written = deploy.write_firmware(model_bytes, out_dir=os.path.join(WORK, "firmware"),
                                source="course.tflite")
print("firmware files:", written["config"], written["model"], f"arena {written['arena_bytes']} B")
print(open(written["config"]).read().splitlines()[0])
