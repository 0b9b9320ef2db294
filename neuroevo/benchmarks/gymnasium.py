"""The gymnasium task's stepping overhead over Gymnasium's raw vector-env step rate.

    python -m neuroevo.benchmarks.gymnasium [--population 100] [--steps 200] [--result FILE]

For each env, one generation of the task's rollout (`neuroevo.tasks.gymnasium.episode_returns`:
P policies, one episode each, a random population of the paper's network with 8 hidden units,
weights uniform in [-1, 1], at most ``--steps`` steps) against the same vector env of P
copies stepped bare, ``reset`` then as many ``step`` calls as the rollout made, with actions
drawn beforehand from the action space. The rate is copy-steps per second: one copy advanced
one step is one copy-step, and only the copies a vector env really steps count (a native vector
env steps every copy; the task steps a sync vector env's live copies only). Overhead = raw
rate / task rate - 1: what the policy's forward pass, the action mapping and the episode
bookkeeping add to the env's own stepping. Each figure is the best of repeated runs
(`neuroevo.benchmarks.timing.best_time`).
"""
import argparse

import torch

from neuroevo.benchmarks.timing import best_time
from neuroevo.docs_tools.results import (RESULT_HELP, command_line, docstring_prose, measured, result_path,
                                          write_result)
from neuroevo.report import markdown_table
from neuroevo.tasks.gymnasium import GymnasiumTask, episode_returns

ENVS = ("CartPole-v1", "Acrobot-v1", "Pendulum-v1", "LunarLander-v3")


def task_rollout(task, genomes, counts):
    """The task's rollout of ``genomes`` (reset seed 0); appends the copy-steps it made."""
    vec = task.vector_env(len(genomes))
    native = not hasattr(vec, "envs")  # a native vector env steps every copy

    def run():
        stepped = []

        def observe(_observations, live):
            stepped.append(vec.num_envs if native else int(live.sum()))

        episode_returns(vec, task.network, genomes, 1, 0, task.max_episode_steps, observe=observe)
        counts.append((len(stepped), sum(stepped)))

    return run


def raw_rollout(vec, n_steps):
    """``reset`` then ``n_steps`` bare ``step`` calls of ``vec`` with pre-drawn actions."""
    vec.action_space.seed(0)
    actions = [vec.action_space.sample() for _ in range(n_steps)]

    def run():
        vec.reset(seed=0)
        for action in actions:
            vec.step(action)

    return run


def overhead(env_id, population=100, steps=200):
    """One env's row: the raw and the task's copy-step rates and the overhead."""
    task = GymnasiumTask(env_id=env_id, hidden=8, max_episode_steps=steps)
    genomes = torch.empty(population, task.n_genes).uniform_(-1, 1, generator=torch.Generator().manual_seed(0))
    counts = []
    task_s = best_time(task_rollout(task, genomes, counts))
    iterations, copy_steps = counts[-1]
    raw_s = best_time(raw_rollout(task.vector_env(population), iterations))
    raw_rate, task_rate = population * iterations / raw_s, copy_steps / task_s
    return {"env": env_id, "population": population, "steps": iterations, "copy_steps": copy_steps,
            "raw_copy_steps_per_s": raw_rate, "task_copy_steps_per_s": task_rate,
            "overhead": raw_rate / task_rate - 1}


COLUMNS = ["env", "P", "steps", "raw k copy-steps/s", "task k copy-steps/s", "overhead"]


def cells(rows):
    return [[r["env"], r["population"], r["steps"], f"{r['raw_copy_steps_per_s'] / 1e3:.1f}",
             f"{r['task_copy_steps_per_s'] / 1e3:.1f}", f"{100 * r['overhead']:.0f}%"] for r in rows]


def main(argv=None):
    parser = argparse.ArgumentParser(prog="python -m neuroevo.benchmarks.gymnasium",
                                     description=__doc__.split("\n")[0])
    parser.add_argument("--population", type=int, default=100)
    parser.add_argument("--steps", type=int, default=200, help="most steps of an episode")
    parser.add_argument("--envs", nargs="+", default=list(ENVS))
    parser.add_argument("--result", type=result_path, help=RESULT_HELP)
    args = parser.parse_args(argv)
    rows = [overhead(env_id, args.population, args.steps) for env_id in args.envs]
    print(markdown_table(COLUMNS, cells(rows)), end="")
    if args.result:
        write_result(args.result, measured(
            __doc__.splitlines()[0], COLUMNS, cells(rows), intro=docstring_prose(__doc__),
            command=command_line("python -m neuroevo.benchmarks.gymnasium", argv), data=rows))


if __name__ == "__main__":
    main()
