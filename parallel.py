"""RockEnv robots stepped in parallel processes: what training collects its rollouts from.

    python -c "import parallel; print(parallel.VecRock([({}, 0), ({}, 1)], 2).observations())"

Each worker process steps its share of the robots in turn, one pipe message a step.
"""
import multiprocessing as mp
import signal
import sys
from typing import NamedTuple

import numpy as np

import rock


class Step(NamedTuple):
    """What VecRock.step returns: one row per robot in each array, and the finished episodes."""
    obs: np.ndarray                   # (N, 45) the next observations (a finished robot's new one)
    reward: np.ndarray                # (N,)
    terminated: np.ndarray            # (N,) bool: the simulation failed (no bootstrap)
    truncated: np.ndarray             # (N,) bool: the time limit, not terminated (bootstrap)
    final_obs: np.ndarray             # (N, 45) the observation each step ended on, to bootstrap
    along: np.ndarray                 # (N,) velocity along the command the action saw, m/s
    coasting: np.ndarray              # (N,) bool: the action was forced to 0
    finished_returns: list            # returns of the episodes that ended in this step


def _worker(conn, env_specs):
    """One process steps its robots in turn (one per robot is slower: examples/benchmark.py)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the trainer's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])  # blocked until it was ignored
    envs = [rock.RockEnv(**task) for task, _ in env_specs]
    obs = [env.reset(seed=seed)[0] for env, (_, seed) in zip(envs, env_specs)]
    total = [0.0] * len(envs)
    while True:
        command, actions = conn.recv()
        if command == "observe":
            conn.send(np.stack(obs))
            continue
        if command == "close":
            for env in envs:
                env.close()
            conn.close()
            return
        rows, finished = [], []
        for i, (env, action) in enumerate(zip(envs, actions)):
            o, reward, terminated, truncated, info = env.step(action)
            total[i] += reward
            final = o
            if terminated or truncated:
                finished.append(total[i])
                o, total[i] = env.reset()[0], 0.0
            along = float(info["velocity"][:2] @ info["command"])
            obs[i] = o
            rows.append((o, reward, terminated, truncated and not terminated, final, along,
                         info["coasting"]))
        conn.send(([np.stack(column) for column in zip(*rows)], finished))


class VecRock:
    """Robots in num_workers processes: robot i is RockEnv(**specs[i][0]), seeded specs[i][1]."""

    def __init__(self, specs, num_workers: int):
        if not 1 <= num_workers <= len(specs):
            raise ValueError(f"num_workers={num_workers} must be in [1, {len(specs)}] (one robot "
                             "at least per process)")
        context = mp.get_context("spawn")
        self.shares = np.array_split(np.arange(len(specs)), num_workers)
        self.pipes, self.processes = [], []
        main = sys.modules["__main__"]
        hidden = {k: main.__dict__.pop(k) for k in ("__file__", "__spec__") if k in main.__dict__}
        main.__spec__ = None
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])  # _worker unblocks it
        try:        # the workers need nothing of __main__: a script of notebook cells with no
            for share in self.shares:       # `if __name__ == "__main__"` is not run again in each
                parent, child = context.Pipe()
                process = context.Process(target=_worker, args=(child, [specs[i] for i in share]),
                                          daemon=True)
                process.start()
                self.pipes.append(parent)
                self.processes.append(process)
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
            del main.__spec__
            main.__dict__.update(hidden)

    def observations(self):
        """The robots' current observations (num_envs, OBS_SIZE)."""
        for pipe in self.pipes:
            pipe.send(("observe", None))
        return np.concatenate([pipe.recv() for pipe in self.pipes])

    def step(self, actions) -> Step:
        for pipe, share in zip(self.pipes, self.shares):
            pipe.send(("step", actions[share]))
        parts, finished = [], []
        for pipe in self.pipes:
            columns, done = pipe.recv()
            parts.append(columns)
            finished += done
        return Step(*[np.concatenate(column) for column in zip(*parts)], finished)

    def close(self):
        for pipe, process in zip(self.pipes, self.processes):
            try:
                pipe.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
