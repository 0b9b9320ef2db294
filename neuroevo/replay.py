"""Play a gymnasium run's best policy on its own: ``neuroevo replay RUN_DIR``.

``best.pt`` holds what that needs (``torch.load(..., weights_only=True)``): the genome, the
recipe, and the observation statistics the policy was evaluated with (``policy_state``). By
default the replay plays the run's test episodes (``task.test_episodes`` reset with
``task.test_seed``), so its mean return is the ``test_return`` of the run's summary.json.
"""
import gc
import json
import math
import os
import sys
from pathlib import Path

import gymnasium
import numpy as np
import torch
from matplotlib.figure import Figure

from neuroevo.checkpoint import CheckpointError, read_data
from neuroevo.recipe import RecipeError, named_code
from neuroevo.resolve import build_settings
from neuroevo.tasks.gymnasium import GymnasiumTask, episode_returns, is_mujoco, make_vector_env

STRIP_FRAMES = 8
VIDEO_FPS = 30


BEST_KEYS = {"genome", "fitness", "generation", "merit", "policy_state", "recipe"}
FIX = "replay a gymnasium run's folder, or run the recipe again"


def _check_best(best, path):
    """Refuse a best.pt that is not a gymnasium run's: its keys and their kinds."""
    if not isinstance(best, dict) or set(best) != BEST_KEYS:
        found = sorted(map(str, best)) if isinstance(best, dict) else type(best).__name__
        raise CheckpointError(f"{path} is not a gymnasium run's best.pt (it holds {found}); {FIX}")
    recipe, genome = best["recipe"], best["genome"]
    if not isinstance(recipe, dict) or not isinstance(recipe.get("task"), dict) \
            or recipe["task"].get("name") != "gymnasium":
        raise CheckpointError(f"{path} is not a gymnasium run's: replay plays gymnasium policies; {FIX}")
    if not isinstance(genome, torch.Tensor) or genome.ndim != 1 or genome.dtype != torch.float32 \
            or not bool(torch.isfinite(genome).all()):
        raise CheckpointError(f"{path}: its genome is not a finite float32 vector; {FIX}")
    for key in ("fitness", "merit"):
        if isinstance(best[key], bool) or not isinstance(best[key], (int, float)) or not math.isfinite(best[key]):
            raise CheckpointError(f"{path}: its {key} is {best[key]!r}, not a finite number; {FIX}")
    generation = best["generation"]
    if isinstance(generation, bool) or not isinstance(generation, int) or generation < 0:
        raise CheckpointError(f"{path}: its generation is {generation!r}, not a count; {FIX}")
    if not isinstance(best["policy_state"], dict):
        raise CheckpointError(f"{path}: its policy state is a {type(best['policy_state']).__name__}; {FIX}")


def load_best(run_dir, trust_code=False):
    """The run's task (built from the recipe saved in best.pt) and the best.pt dict, every
    part checked before use. The recipe is data: code it names (a policy module) is imported
    only with ``trust_code``."""
    path = Path(run_dir) / "best.pt"
    if not path.exists():
        raise RecipeError(f"nothing to replay: no best.pt in {run_dir}")
    best = read_data(path, "gymnasium run's best.pt", FIX)
    _check_best(best, path)
    settings = {k: v for k, v in best["recipe"]["task"].items() if k != "name"}
    code = named_code(GymnasiumTask, settings)
    if code and not trust_code:
        raise RecipeError(f"the recipe in {path} names code to import ({'; '.join(code)}); "
                          "replay imports it only with --trust-code")
    try:
        task = build_settings(GymnasiumTask, settings, "task")
    except RecipeError as error:
        raise CheckpointError(f"{path}: its recipe cannot be run: {error}") from None
    if len(best["genome"]) != task.n_genes:
        raise CheckpointError(f"{path}: its genome has {len(best['genome'])} genes, its recipe's "
                              f"policy {task.n_genes}; {FIX}")
    try:
        task.normalizer_of(best["policy_state"])
    except ValueError as error:
        raise CheckpointError(f"{path}: {error}; {FIX}") from None
    return task, best


def replay(run_dir, episodes=None, seed=None, frames=False, video=False, trust_code=False):
    """Play the best policy of ``run_dir``: ``episodes`` episodes reset with ``seed`` (the run's
    test episodes by default). Returns the returns and their mean; with ``frames``, also a strip
    of frames of the first episode, played alone from ``seed``, saved in the run's figures/;
    with ``video``, that episode as figures/replay.mp4. ``trust_code``: see `load_best`.

    Frames of a MuJoCo env are drawn off-screen with EGL unless ``MUJOCO_GL`` says otherwise
    (MuJoCo's default, GLFW, needs a display); an env that cannot render on this machine is
    one ``RecipeError`` line, which names the renderer tried."""
    if (frames or video) and not os.environ.get("MUJOCO_GL"):  # read as mujoco is imported: by building the task
        os.environ["MUJOCO_GL"] = "egl"
    task, best = load_best(run_dir, trust_code)
    iio = video_module() if video else None  # a missing extra is refused before any work
    episodes = episodes or task.test_episodes
    seed = task.test_seed if seed is None else seed
    returns = task.test_return(best["genome"], best["policy_state"], episodes, seed)
    result = {"episodes": episodes, "seed": seed, "returns": returns.tolist(),
              "mean_return": float(returns.mean())}
    if frames or video:
        images, folder = rendered_episode(task, best, seed), Path(run_dir) / "figures"
        folder.mkdir(exist_ok=True)
        if frames:
            result["frames"] = str(save_frame_strip(images, folder / "replay_frames.png"))
        if video:
            result["video"] = str(save_video(iio, images, folder / "replay.mp4"))
    return result


def rendered_episode(task, best, seed):
    """The frames of the policy's episode from ``seed`` (one copy, ``render_mode="rgb_array"``):
    the frame before each step, rendered when the policy observes it."""
    os.environ.setdefault("SDL_VIDEODRIVER", "dummy")  # off-screen frames: pygame needs no display
    mujoco = is_mujoco(gymnasium.spec(task.env_id))
    # the locomotion models' "track" camera follows the body; a model without one keeps the
    # free camera (Gymnasium's MujocoRenderer), which stays where the episode starts
    camera = {"camera_name": "track"} if mujoco else {}
    vec = make_vector_env(task.env_id, 1, task.kwargs, task.max_episode_steps, render_mode="rgb_array", **camera)
    images, failure, hook = [], None, sys.unraisablehook
    try:
        episode_returns(vec, task.network, best["genome"].unsqueeze(0), 1, seed,
                        task.max_episode_steps, task.normalizer_of(best["policy_state"]),
                        lambda _observations, _live: images.append(np.asarray(vec.render()[0])))
    except Exception as error:  # noqa: BLE001 - the env's renderer, any failure of it
        renderer = f" (MUJOCO_GL={os.environ.get('MUJOCO_GL')!r})" if mujoco else ""
        failure = f"{task.env_id} cannot render frames on this machine{renderer}: {type(error).__name__}: {error}"
        # a renderer left half-built fails again in __del__ as the error is dropped: one line is enough
        sys.unraisablehook = lambda _unraisable: None
    try:
        vec.close()
        gc.collect()
    finally:
        sys.unraisablehook = hook
    if failure:
        raise RecipeError(failure)
    return images


def video_module():
    """imageio's v3 API, with the ffmpeg binary of imageio-ffmpeg (the ``video`` extra)."""
    try:
        import imageio.v3 as iio
        import imageio_ffmpeg  # noqa: F401 - the ffmpeg binary imageio writes with
    except ImportError:
        raise RecipeError("--video needs imageio and imageio-ffmpeg: pip install 'neuroevo[video]'") from None
    return iio


def save_video(iio, images, path):
    """``images`` as an H.264 mp4 at ``VIDEO_FPS`` frames a second, written by ``iio``
    (`video_module`); the frames padded to even sizes, as the codec needs, not resized."""
    frames = np.stack(images)
    pad = [(0, 0), (0, frames.shape[1] % 2), (0, frames.shape[2] % 2), (0, 0)]
    iio.imwrite(path, np.pad(frames, pad), fps=VIDEO_FPS, codec="libx264", macro_block_size=1)
    return path


def save_frame_strip(images, path):
    """``STRIP_FRAMES`` evenly spaced ``images`` side by side, saved at ``path``."""
    picks = np.linspace(0, len(images) - 1, min(STRIP_FRAMES, len(images))).round().astype(int)
    figure = Figure(figsize=(2 * len(picks), 2))
    for k, index in enumerate(picks):
        axes = figure.add_subplot(1, len(picks), k + 1)
        axes.imshow(images[index])
        axes.set_title(f"step {index}", fontsize=8)
        axes.axis("off")
    figure.savefig(path, dpi=100)
    return path


def command(args):
    """``neuroevo replay`` (neuroevo/cli.py): print the replay as JSON; a bad folder or file
    raises ``InputError``, which the command line prints as one line (exit status 2)."""
    result = replay(args.run_dir, args.episodes, args.seed, args.render_frames, args.video, args.trust_code)
    print(json.dumps(result, indent=2))
    return 0
