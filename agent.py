"""The learning agent: its actor-critic network, checkpoints read safely, the trained actor as a
controller.

    python -c "import agent, rock; print(agent.load_policy()(rock.RockEnv().reset(seed=0)[0]))"

A checkpoint (train.py writes one) is a dict of plain tensors and numbers, loaded with torch's
weights_only, so a file can never run code. It carries what rebuilds its network (nanoGPT's
model_args: layer sizes, activation) and the observation definition it was trained on, so that a
policy for another observation layout is refused instead of driving the robot with shuffled
inputs. A shipped policy (ship) is a checkpoint without the optimiser and random-number state.
"""
import hashlib
import io
import math
import os

import configs  # first: it pins the CPU kernels before numpy and torch load
import numpy as np
import torch
import torch.nn as nn

import rock

HERE = os.path.dirname(os.path.abspath(__file__))
SHIPPED_POLICY = os.path.join(HERE, "policies", "rock_policy.pt")
ACTIVATIONS = {"relu": nn.ReLU, "elu": nn.ELU, "tanh": nn.Tanh}


def hidden_sizes(text: str) -> tuple:
    """"512,256,128" -> (512, 256, 128); each size an integer in [1, 4096]."""
    try:
        sizes = tuple(int(size) for size in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or not all(1 <= size <= 4096 for size in sizes):
        raise ValueError(f"hidden = {text!r} must be comma-separated integers in "
                         "[1, 4096], like '512,256,128'")
    return sizes


class ActorCritic(nn.Module):
    """Actor and critic MLPs; a state-independent log-std. The actor's mean, clipped to [-1, 1], is
    the policy."""

    def __init__(self, obs_size=rock.OBS_SIZE, hidden=(512, 256, 128), activation="relu",
                 init_std=1.0):
        super().__init__()

        def mlp(size):
            layers = []
            for width in hidden:
                layers += [nn.Linear(size, width), ACTIVATIONS[activation]()]
                size = width
            return nn.Sequential(*layers, nn.Linear(size, 1))

        self.actor, self.critic = mlp(obs_size), mlp(obs_size)
        self.log_std = nn.Parameter(torch.full((1,), math.log(init_std)))
        self.hidden, self.activation = tuple(hidden), activation
        self.obs_size = obs_size

    def mean(self, obs):
        """The actor's mean action (B, 1) for observations (B, obs_size)."""
        return self.actor(obs)

    def forward(self, obs):
        return self.mean(obs), self.critic(obs).squeeze(-1)                       # (B, 1), (B,)


class PolicyController:
    """The trained actor's mean as a controller: obs (45,) -> action (1,) in [-1, 1]."""

    def __init__(self, model: ActorCritic):
        self.model = model.eval()

    def __call__(self, obs):
        obs = np.asarray(obs, dtype=np.float32)
        if obs.shape != (rock.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the policy takes "
                             f"({rock.OBS_SIZE},)")
        threads = configs.set_threads("one observation")
        try:
            with torch.no_grad():
                return self.model.actor(torch.from_numpy(obs)[None])[0].clamp(-1, 1).numpy()
        finally:
            torch.set_num_threads(threads)


def mac_count(model: ActorCritic) -> int:
    """Multiply-accumulates of one actor inference: sum of in x out over its layers."""
    linears = [m for m in model.actor if isinstance(m, nn.Linear)]
    return sum(m.in_features * m.out_features for m in linears)


def weights_digest(model: nn.Module) -> str:
    """SHA-256 of every parameter's name and float32 bytes: equal digests, equal networks."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().numpy().astype(np.float32).tobytes())
    return digest.hexdigest()


def network_record(model: ActorCritic) -> dict:
    """What rebuilds the network and checks its inputs (nanoGPT's model_args)."""
    return {"hidden": model.hidden, "activation": model.activation,
            "obs_spec": [list(item) for item in rock.OBS_SPEC],
            "obs_history": rock.OBS_HISTORY}


def save_atomic(state, path):
    tmp = path + ".tmp"
    torch.save(state, tmp)
    os.replace(tmp, path)  # a crash mid-write never leaves a half checkpoint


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


def load_policy(path=SHIPPED_POLICY) -> PolicyController:
    """A controller from a checkpoint or shipped policy; the network is rebuilt from what it
    stores."""
    state = load_checkpoint(path)
    model = ActorCritic(hidden=tuple(state["hidden"]), activation=state["activation"])
    model.load_state_dict(state["model"])
    return PolicyController(model)


def ship(checkpoint, path=SHIPPED_POLICY) -> str:
    """The policy part of a checkpoint (weights, shapes, observation definition, settings), without
    the optimiser and RNG state: what policies/ holds and load_policy reads; beside it the run's
    log.csv as NAME_log.csv, the two written together (firmware.write_together)."""
    import firmware
    state = load_checkpoint(checkpoint)
    log = os.path.join(os.path.dirname(os.path.abspath(checkpoint)), "log.csv")
    log_bytes = open(log, "rb").read()                    # no log, no ship: FileNotFoundError
    keep = ("model", "hidden", "activation", "obs_spec", "obs_history", "config",
            "extension", "iteration", "steps", "elapsed_s", "early_digest", "early_kernels")
    policy = io.BytesIO()
    torch.save({key: state[key] for key in keep if key in state}, policy)
    firmware.write_together({path: policy.getvalue(),
                             os.path.splitext(path)[0] + "_log.csv": log_bytes})
    return path
