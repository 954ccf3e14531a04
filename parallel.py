"""RockEnv robots stepped in parallel processes: what training collects its rollouts from.

    python -c "import parallel; print(parallel.VecRock([({}, 0), ({}, 1)], 2).observations())"

Each worker process holds its share of the robots and steps them in turn (one pipe message a step
for all of them, not one per robot: a process per robot, as gymnasium's AsyncVectorEnv does, is
slower on two cores, see examples/benchmark.py). A finished robot is reset at once, and the
observation it ended on is returned beside the new one, so that a cut-off episode can be
bootstrapped from the state it was cut off in.
"""
import multiprocessing as mp
import signal
import sys

import configs  # noqa: F401  first: it pins the CPU kernels before numpy and torch load
import numpy as np

import rock


def _worker(conn, env_specs):
    """One simulation process: steps its robots in turn, resets finished ones, returns arrays."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)          # Ctrl-C is the trainer's to handle
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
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
    """Robots in num_workers processes, robot i built as RockEnv(**specs[i][0]) and first reset
    with seed specs[i][1]; step(actions) -> (obs, rewards, terminated, truncated, final_obs,
    velocity along the command the action saw, coasting), finished episodes' returns."""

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
        try:        # the workers need nothing of __main__: a script of notebook cells with no
            for share in self.shares:       # `if __name__ == "__main__"` is not run again in each
                parent, child = context.Pipe()
                process = context.Process(
                    target=_worker, args=(child, [specs[i] for i in share]),
                    daemon=True)
                process.start()
                self.pipes.append(parent)
                self.processes.append(process)
        finally:
            del main.__spec__
            main.__dict__.update(hidden)

    def observations(self):
        """The robots' current observations (num_envs, OBS_SIZE)."""
        for pipe in self.pipes:
            pipe.send(("observe", None))
        return np.concatenate([pipe.recv() for pipe in self.pipes])

    def step(self, actions):
        for pipe, share in zip(self.pipes, self.shares):
            pipe.send(("step", actions[share]))
        parts, finished = [], []
        for pipe in self.pipes:
            columns, done = pipe.recv()
            parts.append(columns)
            finished += done
        return [np.concatenate(column) for column in zip(*parts)], finished

    def close(self):
        for pipe, process in zip(self.pipes, self.processes):
            try:
                pipe.send(("close", None))
            except (BrokenPipeError, OSError):
                pass
            process.join(timeout=10)
            if process.is_alive():
                process.terminate()
