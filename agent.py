"""The learning agent: its actor-critic network, the trained actor as a controller, and its
checkpoints: saved with their model_args, loaded safely (weights_only), resumed and shipped.

    python -c "import agent, rock; print(agent.load_policy()(rock.RockEnv().reset(seed=0)[0]))"

A checkpoint is a dict of plain tensors and numbers, so weights_only loading can never run code; it
carries its network's sizes and the observation layout it was trained on, checked when it loads.
"""
from dataclasses import asdict
import csv
import hashlib
import io
import math
import os
import random
import signal
import threading
import time

import numpy as np
import torch
import torch.nn as nn

import cpu
import robot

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


def dropped_inputs(text: str) -> tuple:
    """"history,sin_projection_angle" -> ("history", "sin_projection_angle"), each checked by
    input_mask; "" -> () (TrainConfig.drop_inputs)."""
    names = tuple(filter(None, text.split(",")))
    input_mask(names)
    return names


def input_mask(dropped=()) -> np.ndarray:
    """(OBS_SIZE,) float32: 0 for each dropped input, 1 for the rest. dropped holds names of
    robot.OBS_SPEC (that value in every frame) and "history" (frames t-1 and t-2 entirely)."""
    keep = np.ones((robot.OBS_HISTORY, len(robot.OBS_SPEC)), np.float32)
    for name in dropped:
        if name == "history":
            keep[1:] = 0
        elif name in robot.OBS_INDEX:
            keep[:, robot.OBS_INDEX[name]] = 0
        else:
            raise ValueError(f"dropped input {name!r} is not 'history' nor one of "
                             f"robot.OBS_SPEC's {list(robot.OBS_INDEX)}")
    return keep.reshape(-1)


class ActorCritic(nn.Module):
    """Actor and critic MLPs, a state-independent log-std; the clipped actor mean is the policy.
    dropped (input_mask's names): inputs both networks never see. Their columns of the first
    layers' weights start at 0 and their gradients are zeroed, so Adam leaves them at 0 (as if
    the input were always 0): the weights need no mask elsewhere, deploy and the firmware run them.
    """

    def __init__(self, obs_size=robot.OBS_SIZE, hidden=(512, 256, 128), activation="relu",
                 init_std=1.0, dropped=()):
        super().__init__()

        def mlp(size):
            layers = []
            for width in hidden:
                layers += [nn.Linear(size, width), ACTIVATIONS[activation]()]
                size = width
            return nn.Sequential(*layers, nn.Linear(size, 1))
        self.actor, self.critic = mlp(obs_size), mlp(obs_size)
        self.log_std = nn.Parameter(torch.full((1,), math.log(init_std)))
        self.hidden, self.activation, self.obs_size = tuple(hidden), activation, obs_size
        self.dropped, self.keep = tuple(dropped), torch.from_numpy(input_mask(dropped))
        if self.dropped:
            for first in (self.actor[0], self.critic[0]):
                first.weight.register_hook(lambda grad: grad * self.keep)
                with torch.no_grad():
                    first.weight.mul_(self.keep)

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
        if obs.shape != (robot.OBS_SIZE,):
            raise ValueError(f"observation of shape {obs.shape}; the policy takes "
                             f"({robot.OBS_SIZE},)")
        threads = cpu.set_threads("one observation")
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
    return {"hidden": model.hidden, "activation": model.activation, "dropped": list(model.dropped),
            "obs_spec": [list(item) for item in robot.OBS_SPEC], "obs_history": robot.OBS_HISTORY}


def load_checkpoint(path) -> dict:
    """A checkpoint or shipped policy, loaded without running code; else ValueError naming it."""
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
    ours = [tuple(item) for item in robot.OBS_SPEC]
    if spec != ours or state["obs_history"] != robot.OBS_HISTORY:
        diff = next((f"position {k}: {a} here, {b} in the file"
                     for k, (a, b) in enumerate(zip(ours, spec)) if a != b),
                    f"{len(ours)} values here, {len(spec)} in the file")
        raise ValueError(f"{path}: its observation definition differs from robot.OBS_SPEC ({diff}; "
                         f"history {state['obs_history']} vs {robot.OBS_HISTORY}); retrain for it")
    return state


def load_policy(path=SHIPPED_POLICY) -> PolicyController:
    """A controller from a checkpoint or shipped policy, its network rebuilt from what it stores."""
    state = load_checkpoint(path)
    dropped = tuple(state.get("dropped", ()))                  # files before the option: none
    model = ActorCritic(hidden=tuple(state["hidden"]), activation=state["activation"],
                        dropped=dropped)
    model.load_state_dict(state["model"])
    firsts = (model.actor[0], model.critic[0])
    if any(bool((first.weight * (1 - model.keep)).any()) for first in firsts):
        raise ValueError(f"{path}: its weights use the inputs it records as dropped, {dropped}")
    return PolicyController(model)


def ship(checkpoint, path=SHIPPED_POLICY) -> str:
    """Writes a checkpoint's policy part (load_policy's input) and its log.csv as NAME_log.csv."""
    state = load_checkpoint(checkpoint)
    log = os.path.join(os.path.dirname(os.path.abspath(checkpoint)), "log.csv")
    log_bytes = open(log, "rb").read()                    # no log, no ship: FileNotFoundError
    keep = ("model", "hidden", "activation", "dropped", "obs_spec", "obs_history", "config",
            "extension", "iteration", "steps", "elapsed_s", "early_digest", "early_kernels")
    policy = io.BytesIO()
    torch.save({key: state[key] for key in keep if key in state}, policy)
    write_together({path: policy.getvalue(), os.path.splitext(path)[0] + "_log.csv": log_bytes})
    return path


EARLY_ITERATIONS = 2  # then the weights' digest and cpu.kernels() are kept, for a replay test
LOG_COLUMNS = ["iteration", "steps", "steps_per_s", "sim_steps_per_s", "mean_return",
               "velocity_along_m_s", "policy_loss", "value_loss", "entropy", "kl", "clip_fraction",
               "explained_variance", "lr", "std", "elapsed_s"]
"""kl: mean minibatch KL from the rollout's policy; clip_fraction: share of |ratio - 1| > clip."""


class Run:
    """A run's checkpoint.pt and log.csv in config.run_dir, resumed if config.resume. In `with run:`
    Ctrl-C or SIGTERM stops it at the iteration's end and checkpoints there; twice: at once."""

    def __init__(self, config, extension, model, optimizer):
        self.config, self.extension = config, extension
        self.model, self.optimizer = model, optimizer
        self.iteration, self.steps, self.elapsed_before, self.lr = 0, 0, 0.0, config.learning_rate
        self.early_digest = self.early_kernels = self.stop_signal = None
        if config.resume:
            state = check_resume(config.resume, asdict(config), config.__dataclass_fields__,
                                 extension.settings())
            self.iteration, self.steps, self.elapsed_before, self.lr = (
                state[k] for k in ("iteration", "steps", "elapsed_s", "lr"))
            if set(extension.settings()) != set(state.get("extension", {})):
                raise ValueError(f"--resume {config.resume}: its extension settings are "
                                 f"{sorted(state.get('extension', {}))}; resume it with the "
                                 "script that wrote it")
            restore(state, model, optimizer)
            extension.load_state_dict(state.get("extension_state", {}), model)
            self.early_digest, self.early_kernels = state.get("early_digest"), state.get(
                "early_kernels")
        os.makedirs(config.run_dir, exist_ok=True)
        self.checkpoint = os.path.join(config.run_dir, "checkpoint.pt")
        self.log_path = os.path.join(config.run_dir, "log.csv")
        rows = list(csv.reader(open(self.log_path, newline=""))) if os.path.exists(
            self.log_path) and self.iteration else []
        keep = rows[:1] + [row for row in rows[1:] if row and int(row[0]) <= self.iteration]
        text = io.StringIO()
        csv.writer(text).writerows(keep)
        write_together({self.log_path: text.getvalue()})
        self.start = time.time()                 # rows after the checkpoint are trained again

    def elapsed_s(self) -> float:
        return self.elapsed_before + time.time() - self.start

    def __enter__(self):
        self.previous = {}
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self.previous[sig] = signal.signal(sig, self._stop)
        self.log_file = open(self.log_path, "a", newline="")
        self.writer = csv.writer(self.log_file)
        if self.iteration == 0:
            self.writer.writerow(LOG_COLUMNS)
        return self

    def _stop(self, signum, frame):
        if self.stop_signal is not None:
            raise KeyboardInterrupt(f"signal {signum} again: stopped at once")
        self.stop_signal = signal.Signals(signum).name
        print(f"{self.stop_signal}: stopping at the end of this iteration (again: at once)",
              flush=True)

    def log(self, row: dict):
        """One row of LOG_COLUMNS (a dict keyed by them), after each iteration."""
        self.writer.writerow([row[name] for name in LOG_COLUMNS])
        if self.iteration == EARLY_ITERATIONS:
            self.early_digest, self.early_kernels = weights_digest(self.model), cpu.kernels()

    def save(self):
        self.log_file.flush()
        save_checkpoint(self.checkpoint, self.model, self.optimizer, config=asdict(self.config),
                        extension=self.extension.settings(),
                        extension_state=self.extension.state_dict(), iteration=self.iteration,
                        steps=self.steps, lr=self.lr, elapsed_s=self.elapsed_s(),
                        early_digest=self.early_digest, early_kernels=self.early_kernels)

    def __exit__(self, kind, error, traceback):
        for sig, handler in self.previous.items():
            signal.signal(sig, handler)
        self.log_file.close()
        return False


def save_checkpoint(path, model, optimizer, **record):
    """Writes a training checkpoint: network, optimiser, both RNG states and record, atomically."""
    state = {"model": model.state_dict(), "optimizer": optimizer.state_dict(), **record,
             **network_record(model), "torch_rng": torch.get_rng_state(),
             "numpy_rng": numpy_rng_state()}
    data = io.BytesIO()
    torch.save(state, data)
    write_together({path: data.getvalue()})


def restore(state, model, optimizer):
    """A training checkpoint's weights, optimiser and random-number states put back."""
    model.load_state_dict(state["model"])
    optimizer.load_state_dict(state["optimizer"])
    torch.set_rng_state(state["torch_rng"])
    np.random.set_state(numpy_rng_state(state["numpy_rng"]))


def seed_all(seed: int):
    """Seeds Python's, numpy's and torch's random-number generators: all that a run draws from."""
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def numpy_rng_state(saved=None):
    """numpy's global RNG state as tensors and numbers weights_only can load, or back from them."""
    if saved is None:
        name, keys, position, has_gauss, gauss = np.random.get_state()
        return {"name": name, "keys": torch.as_tensor(keys.astype(np.int64)),
                "position": int(position), "has_gauss": int(has_gauss), "gauss": float(gauss)}
    return (saved["name"], saved["keys"].numpy().astype(np.uint32), saved["position"],
            saved["has_gauss"], saved["gauss"])


def check_resume(path, given: dict, fields, extension: dict | None = None) -> dict:
    """The training checkpoint at path; ValueError if shipped, outdated or given settings differ.
    fields: the config's __dataclass_fields__ (a field newer than the file counts at its default).
    """
    state = load_checkpoint(path)
    if "optimizer" not in state:
        raise ValueError(f"{path}: a shipped policy, not a training checkpoint (no optimiser "
                         "state)")
    saved, saved_extension = state["config"], state.get("extension", {})
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise ValueError(f"{path} was written by an older train.py (settings {unknown} are gone); "
                         "it cannot be resumed, only loaded")
    newer = {k: f.default for k, f in fields.items()}          # fields added since: their default
    differ = {k: (v, saved.get(k, newer[k])) for k, v in given.items()
              if k not in ("resume", "total_steps") and saved.get(k, newer[k]) != v}
    differ.update({k: (v, saved_extension.get(k)) for k, v in (extension or {}).items()
                   if saved_extension.get(k) != v})
    if differ:
        raise ValueError(f"--resume {path}: the checkpoint was trained with other settings (given, "
                         f"saved): {differ}; leave those flags out")
    return state


def write_together(contents: dict) -> list:
    """Writes {path: text or bytes} atomically: to temporaries, then renamed (never half a file)."""
    temporary = []
    try:
        for path, data in contents.items():
            os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
            with open(f"{path}.tmp", "wb") as f:
                temporary.append(f"{path}.tmp")
                f.write(data.encode() if isinstance(data, str) else data)
        for path in contents:
            os.replace(f"{path}.tmp", path)
    finally:
        for tmp in temporary:
            if os.path.exists(tmp):
                os.remove(tmp)
    return list(contents)
