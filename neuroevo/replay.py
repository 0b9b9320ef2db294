"""Play a gymnasium run's best policy on its own: ``neuroevo replay RUN_DIR``.

``best.pt`` holds what that needs (``torch.load(..., weights_only=True)``): the genome, the
recipe, and the observation statistics the policy was evaluated with (``policy_state``). By
default the replay plays the run's test episodes (``task.test_episodes`` reset with
``task.test_seed``), so its mean return is the ``test_return`` of the run's summary.json.
"""
import json
import os
import sys
from pathlib import Path

import numpy as np
import torch
from matplotlib.figure import Figure

from neuroevo.recipe import RecipeError, build_settings
from neuroevo.tasks.gymnasium import GymnasiumTask, episode_returns, make_vector_env

STRIP_FRAMES = 8


def load_best(run_dir):
    """The run's task (built from the recipe saved in best.pt) and the best.pt dict."""
    path = Path(run_dir) / "best.pt"
    if not path.exists():
        raise RecipeError(f"nothing to replay: no best.pt in {run_dir}")
    best = torch.load(path, weights_only=True)
    settings = dict(best["recipe"]["task"])
    if settings.pop("name") != "gymnasium":
        raise RecipeError(f"{run_dir} is not a gymnasium run: replay plays gymnasium policies")
    return build_settings(GymnasiumTask, settings, "task"), best


def replay(run_dir, episodes=None, seed=None, frames=False):
    """Play the best policy of ``run_dir``: ``episodes`` episodes reset with ``seed`` (the run's
    test episodes by default). Returns the returns and their mean; with ``frames``, also a strip
    of frames of the first episode, played alone from ``seed``, saved in the run's figures/."""
    task, best = load_best(run_dir)
    episodes = episodes or task.test_episodes
    seed = task.test_seed if seed is None else seed
    returns = task.test_return(best["genome"], best["policy_state"], episodes, seed)
    result = {"episodes": episodes, "seed": seed, "returns": returns.tolist(),
              "mean_return": float(returns.mean())}
    if frames:
        result["frames"] = str(save_frame_strip(task, best, seed, Path(run_dir) / "figures"))
    return result


def save_frame_strip(task, best, seed, folder):
    """Render the policy's episode from ``seed`` (one copy, ``render_mode="rgb_array"``) and save
    ``STRIP_FRAMES`` evenly spaced frames side by side as ``replay_frames.png``."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # off-screen frames: pygame needs no display
    vec = make_vector_env(task.env_id, 1, task.kwargs, task.max_episode_steps, render_mode="rgb_array")
    images = []  # the frame before each step, rendered when the policy observes it
    episode_returns(vec, task.network, task.population_of(best["genome"].unsqueeze(0)), 1, seed,
                    task.max_episode_steps, task.normalizer_of(best["policy_state"]),
                    lambda _: images.append(np.asarray(vec.render()[0])))
    vec.close()
    picks = np.linspace(0, len(images) - 1, min(STRIP_FRAMES, len(images))).round().astype(int)
    figure = Figure(figsize=(2 * len(picks), 2))
    for k, index in enumerate(picks):
        axes = figure.add_subplot(1, len(picks), k + 1)
        axes.imshow(images[index])
        axes.set_title(f"step {index}", fontsize=8)
        axes.axis("off")
    folder.mkdir(exist_ok=True)
    figure.savefig(folder / "replay_frames.png", dpi=100)
    return folder / "replay_frames.png"


def command(args):
    """``neuroevo replay`` (neuroevo/cli.py): print the replay as JSON; exit status 2 on a bad folder."""
    try:
        result = replay(args.run_dir, args.episodes, args.seed, args.render_frames)
    except RecipeError as error:
        print(f"neuroevo: error: {error}", file=sys.stderr)
        return 2
    print(json.dumps(result, indent=2))
    return 0
