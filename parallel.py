"""RockEnv robots stepped in parallel processes: what training collects its rollouts from.

    python -c "import parallel; print(parallel.VecRock([({}, 0), ({}, 1)], 2).observations())"

The robots are split into num_workers shares, one per core. The calling process steps the first
share itself while worker processes step the others, each its robots in turn, one pipe message a
step: num_workers processes in all, none waiting for a core while another holds it.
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


class Share:
    """Robots stepped in turn in one process: robot i is RockEnv(**specs[i][0]), seeded
    specs[i][1]."""

    def __init__(self, specs):
        self.envs = [rock.RockEnv(**task) for task, _ in specs]
        self.obs = [env.reset(seed=seed)[0] for env, (_, seed) in zip(self.envs, specs)]
        self.total = [0.0] * len(self.envs)

    def step(self, actions) -> tuple:
        """Each robot one step (a finished one reset): (Step's arrays, the finished returns)."""
        rows, finished = [], []
        for i, (env, action) in enumerate(zip(self.envs, actions)):
            o, reward, terminated, truncated, info = env.step(action)
            self.total[i] += reward
            final = o
            if terminated or truncated:
                finished.append(self.total[i])
                o, self.total[i] = env.reset()[0], 0.0
            along = float(info["velocity"][:2] @ info["command"])
            self.obs[i] = o
            rows.append((o, reward, terminated, truncated and not terminated, final, along,
                         info["coasting"]))
        return [np.stack(column) for column in zip(*rows)], finished

    def close(self):
        for env in self.envs:
            env.close()


def _worker(conn, specs):
    """A worker process: its Share, stepped on each message."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # a terminal's Ctrl-C is the trainer's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, [signal.SIGINT])  # blocked until it was ignored
    share = Share(specs)
    while True:
        command, actions = conn.recv()
        if command == "observe":
            conn.send(np.stack(share.obs))
        elif command == "close":
            share.close()
            conn.close()
            return
        else:
            conn.send(share.step(actions))


class VecRock:
    """Robots in num_workers processes (this one and num_workers - 1 workers): robot i is
    RockEnv(**specs[i][0]), seeded specs[i][1]."""

    def __init__(self, specs, num_workers: int):
        if not 1 <= num_workers <= len(specs):
            raise ValueError(f"num_workers={num_workers} must be in [1, {len(specs)}] (one robot "
                             "at least per process)")
        context = mp.get_context("spawn")
        self.shares = np.array_split(np.arange(len(specs)), num_workers)
        self.pipes, self.processes, self.local = [], [], None
        main = sys.modules["__main__"]
        hidden = {k: main.__dict__.pop(k) for k in ("__file__", "__spec__") if k in main.__dict__}
        main.__spec__ = None
        blocked = signal.pthread_sigmask(signal.SIG_BLOCK, [signal.SIGINT])  # _worker unblocks it
        try:        # the workers need nothing of __main__: a script of notebook cells with no
            for share in self.shares[1:]:   # `if __name__ == "__main__"` is not run again in each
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
        try:
            self.local = Share([specs[i] for i in self.shares[0]])  # while the workers build
        except Exception:
            self.close()
            raise

    def observations(self):
        """The robots' current observations (num_envs, OBS_SIZE)."""
        for pipe in self.pipes:
            pipe.send(("observe", None))
        return np.concatenate([np.stack(self.local.obs)] + [pipe.recv() for pipe in self.pipes])

    def step(self, actions) -> Step:
        for pipe, share in zip(self.pipes, self.shares[1:]):
            pipe.send(("step", actions[share]))
        columns, finished = self.local.step(actions[self.shares[0]])   # the workers step theirs
        parts = [columns]
        for pipe in self.pipes:
            columns, done = pipe.recv()
            parts.append(columns)
            finished += done
        return Step(*[np.concatenate(column) for column in zip(*parts)], finished)

    def close(self):
        if self.local is not None:
            self.local.close()
        for pipe, process in zip(self.pipes, self.processes):
            try:
                pipe.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
