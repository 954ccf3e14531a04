"""A training run on disk: its checkpoint.pt and log.csv, saved, resumed and trimmed.

    python -c "import checkpoints; print(checkpoints.LOG_COLUMNS)"

train.train() opens a Run. A resumed run (TrainConfig.resume) gets its weights, optimiser,
random-number states and progress back, after its settings are checked against the ones it was
trained with, and its log keeps only the rows up to the checkpoint (the iterations after it are
trained again). Every write is atomic: a crash mid-write never leaves half a file. Inside `with
run:`, Ctrl-C and SIGTERM save a checkpoint before they stop the run.
"""
from dataclasses import asdict
import csv
import os
import random
import signal
import time

import configs  # first: it pins the CPU kernels before numpy and torch load
import numpy as np

import agent
import torch

EARLY_ITERATIONS = 2
"""The weights after this many iterations are digested into the checkpoint (Run.early_digest), with
the kernels that computed them (configs.kernels): a test replays them to show that a run's command
still trains what it trained, bit for bit where the kernels are the same."""
LOG_COLUMNS = ["iteration", "steps", "steps_per_s", "sim_steps_per_s", "mean_return",
               "velocity_along_m_s", "policy_loss", "value_loss", "entropy", "kl", "clip_fraction",
               "explained_variance", "lr", "std", "elapsed_s"]
"""The training log's columns, one row per iteration: kl is the mean KL divergence of each
minibatch's updated policy from the rollout's, clip_fraction the share of samples whose probability
ratio left [1 - clip, 1 + clip], explained_variance how much of the returns' variance the critic
predicted before the update (train.explained_variance)."""


class Run:
    """The run of config (a train.TrainConfig) in config.run_dir, resumed from config.resume if
    set; iteration, steps and lr are its progress, which train() advances."""

    def __init__(self, config, extension: dict, model, optimizer):
        self.config, self.extension = config, extension
        self.model, self.optimizer = model, optimizer
        self.iteration, self.steps, self.elapsed_before, self.lr = 0, 0, 0.0, config.learning_rate
        self.early_digest, self.early_kernels = None, None
        if config.resume:
            settings = asdict(config)
            state = check_resume(config.resume, settings, settings, extension, whole_extension=True)
            self.iteration, self.steps, self.elapsed_before, self.lr = (
                state[k] for k in ("iteration", "steps", "elapsed_s", "lr"))
            restore(state, model, optimizer)
            self.early_digest, self.early_kernels = state.get("early_digest"), state.get(
                "early_kernels")
        os.makedirs(config.run_dir, exist_ok=True)
        self.checkpoint = os.path.join(config.run_dir, "checkpoint.pt")
        self.log_path = os.path.join(config.run_dir, "log.csv")
        trim_log(self.log_path, self.iteration)      # rows after the checkpoint are trained again
        self.start = time.time()                     # wall time counts the warm start too

    def elapsed_s(self) -> float:
        return self.elapsed_before + time.time() - self.start

    def __enter__(self):
        self.previous_sigterm = signal.signal(signal.SIGTERM, _raise_interrupt)
        self.log_file = open(self.log_path, "a", newline="")
        self.writer = csv.writer(self.log_file)
        if self.iteration == 0:
            self.writer.writerow(LOG_COLUMNS)
        return self

    def log(self, row: dict):
        """One row of LOG_COLUMNS (a dict keyed by them), after each iteration."""
        self.writer.writerow([row[name] for name in LOG_COLUMNS])
        if self.iteration == EARLY_ITERATIONS:
            self.early_digest = agent.weights_digest(self.model)
            self.early_kernels = configs.kernels()

    def save(self):
        self.log_file.flush()
        save_checkpoint(self.checkpoint, self.model, self.optimizer, config=asdict(self.config),
                        extension=self.extension, iteration=self.iteration, steps=self.steps,
                        lr=self.lr, elapsed_s=self.elapsed_s(), early_digest=self.early_digest,
                        early_kernels=self.early_kernels)

    def __exit__(self, kind, error, traceback):
        try:
            if kind is not None and issubclass(kind, KeyboardInterrupt):
                self.save()
                script = "recipe.py" if self.extension else "train.py"
                print(f"interrupted: checkpoint at iteration {self.iteration} in "
                      f"{self.checkpoint}; go on with python {script} --resume "
                      f"{self.checkpoint}", flush=True)
        finally:
            signal.signal(signal.SIGTERM, self.previous_sigterm)
            self.log_file.close()
        return False


def _raise_interrupt(signum, frame):
    raise KeyboardInterrupt(f"signal {signum}")          # SIGTERM saves like Ctrl-C


def check_resume(path, given: dict, fields, extension: dict | None = None,
                 whole_extension: bool = False) -> dict:
    """The training checkpoint at path, checked for resuming (the one place that checks it):
    ValueError if it is a shipped policy, was written with settings that fields (the TrainConfig
    fields) no longer has, a given setting (resume and total_steps excepted) or extension setting
    differs from its own (whole_extension: the extension's settings must be all of its own), or it
    has trained the given total_steps (default: its own) already."""
    state = agent.load_checkpoint(path)
    if "optimizer" not in state:
        raise ValueError(f"{path}: a shipped policy, not a training checkpoint (no optimiser "
                         "state)")
    saved, saved_extension = state["config"], state.get("extension", {})
    unknown = sorted(set(saved) - set(fields))
    if unknown:
        raise ValueError(f"{path} was written by an older train.py (settings {unknown} are gone); "
                         "it cannot be resumed, only loaded")
    differ = {k: (v, saved.get(k)) for k, v in given.items()
              if k not in ("resume", "total_steps") and saved.get(k) != v}
    extension = extension or {}
    differ.update({k: (v, saved_extension.get(k)) for k, v in extension.items()
                   if saved_extension.get(k) != v})
    if whole_extension and set(extension) != set(saved_extension):
        differ["extension"] = (sorted(extension), sorted(saved_extension))
    if differ:
        raise ValueError(f"--resume {path}: the checkpoint was trained with other settings (given, "
                         f"saved): {differ}; leave those flags out")
    total_steps = given.get("total_steps") or saved["total_steps"]
    if state["steps"] >= total_steps:
        raise ValueError(f"{path} has already trained {state['steps']} steps: give total_steps "
                         f"above that to go on (it is {total_steps})")
    return state


def save_checkpoint(path, model, optimizer, **record):
    """A training checkpoint: weights, optimiser, what rebuilds the network, both random-number
    states and record (settings, progress); written atomically."""
    agent.save_atomic({"model": model.state_dict(), "optimizer": optimizer.state_dict(),
                        **record, **agent.network_record(model),
                        "torch_rng": torch.get_rng_state(), "numpy_rng": numpy_rng_state()}, path)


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
    """numpy's global RNG state as plain tensors and numbers (what weights_only loading accepts), or
    back from them."""
    if saved is None:
        name, keys, position, has_gauss, gauss = np.random.get_state()
        return {"name": name, "keys": torch.as_tensor(keys.astype(np.int64)),
                "position": int(position), "has_gauss": int(has_gauss), "gauss": float(gauss)}
    return (saved["name"], saved["keys"].numpy().astype(np.uint32), saved["position"],
            saved["has_gauss"], saved["gauss"])


def trim_log(csv_path, iteration):
    """Keep the log's rows up to the checkpoint's iteration (atomically); none for a fresh run."""
    if not os.path.exists(csv_path):
        return
    with open(csv_path, newline="") as f:
        rows = [row for row in csv.reader(f)]
    keep = [rows[0]] + [row for row in rows[1:] if row and int(row[0]) <= iteration] \
        if iteration and rows else []
    with open(csv_path + ".tmp", "w", newline="") as f:
        csv.writer(f).writerows(keep)
    os.replace(csv_path + ".tmp", csv_path)
