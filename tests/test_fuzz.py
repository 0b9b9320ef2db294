"""Fuzzing the command line: every bad input is refused before any work with exit status 2,
exactly one line on stderr that names the key or argument, no traceback and no run folder.

The cases are generated: every key of every shipped recipe (its resolved form, defaults
included) set with ``--set`` to each of ``BAD_VALUES`` and ``BAD_FOR_KIND`` (wrong types,
non-finite, huge, negative, zero, empty, booleans), and every command-line flag given bad
values. A value that is in fact valid for a key is listed in ``VALID`` (it may be accepted, or
refused cleanly where it clashes with another key). ``Run.open`` is replaced by a trap, so an
input accepted by mistake is counted, never run. The slow tier (``-m slow``) adds random byte
edits of every recipe file.
"""
import random
import shutil
from pathlib import Path

import pytest

from neuroevo import cli
from neuroevo.recipe import load_recipe
from neuroevo.resolve import resolve
from neuroevo.run import Run

RECIPES = sorted((Path(__file__).parent.parent / "recipes").glob("*.toml"))

# label -> the TOML text given to --set, for every key
BAD_VALUES = {
    "string": '"x"', "empty string": '""', "empty list": "[]", "table": "{a = 1}",
    "true": "true", "false": "false", "nan": "nan", "inf": "inf", "-inf": "-inf",
    "1e308": "1e308", "-1e308": "-1e308", "2**64": str(2**64), "10**30": str(10**30),
    "-1": "-1", "zero": "0", "[false, true]": "[false, true]", "[nan, 1]": "[nan, 1.0]",
    "[-1e308, 1e308]": "[-1e308, 1e308]",
}
# ... and for keys of one kind (by the resolved recipe's value): values of the wrong type
BAD_FOR_KIND = {
    int: {"fraction": "1.5", "list": "[1, 2]"},
    float: {"list": "[1, 2]"},
    str: {"number": "1", "list": '["x"]'},
    bool: {"number": "1", "word": '"yes"'},
    list: {"three": "[1, 2, 3]", "number": "1.0"},
}

# Values above that are in fact right for a key.
ZERO_IS_VALID = {"task.initial_angle", "task.cart_friction", "task.pole_friction",
                 "task.encoder_resolution", "task.generalization_threshold", "task.data_seed",
                 "task.window", "optimizer.elitism", "optimizer.pc", "optimizer.pc_low",
                 "optimizer.pm_low", "optimizer.pm", "task.robust_starts",
                 "task.hidden"}  # a cart-pole network without hidden layer (an arm's is refused)
# Hyperparameters with no upper limit: a capping factor k >= 1 (the MGA's eq. 1 caps nothing
# for a huge k), a temperature in fitness units, Adam's eps, SNES's learning rate of the mean and
# ARS's step size (checked finite > 0 only); and mutation_scale for binary genomes, which bit
# flips never read.
HUGE_IS_VALID = {"1e308", "2**64", "10**30"}
VALID = {**{key: {"zero"} for key in ZERO_IS_VALID},
         "task.black_box": {"true", "false"}, "run.stop_on_success": {"true", "false"},
         "task.input_scale": {"three"},  # one a non-Markov input: x, theta1, theta2
         "run.figures": {"true", "false"}, "task.bias": {"true", "false"},
         # the Gymnasium task: no kwargs; the spec's step limit; a module read only with
         # policy = "module"; any return as the threshold to reach
         "task.env_kwargs": {"empty list"}, "task.max_episode_steps": {"zero"},
         "task.module": {"string", "empty string"}, "task.normalize_observations": {"true", "false"},
         "task.success_return": HUGE_IS_VALID | {"-1e308", "-1", "zero"}, "task.test_seed": {"zero"},
         "task.reward_shift": {"-1", "zero"},  # no shift, or a bonus of 1 a step
         "optimizer.k": HUGE_IS_VALID, "optimizer.t0": HUGE_IS_VALID, "optimizer.eps": HUGE_IS_VALID,
         "optimizer.eta_mean": HUGE_IS_VALID, "optimizer.step_size": HUGE_IS_VALID}
BINARY_GENOMES_VALID = {"optimizer.mutation_scale": HUGE_IS_VALID}


class Accepted(Exception):
    """Raised by the trap in place of Run.open: the input was accepted."""


@pytest.fixture
def trap(monkeypatch):
    def accepted(self, progress=True):
        raise Accepted
    monkeypatch.setattr(Run, "open", accepted)


def outcome(argv, capsys, out):
    """``("refused", line)`` for a clean refusal, else ``("accepted" | "traceback" |
    "unclear", text)``; ``out`` must not exist afterwards."""
    try:
        code = cli.main(argv)
    except Accepted:
        return "accepted", ""
    except Exception as error:  # noqa: BLE001 - the fuzz counts any escaping exception
        return "traceback", f"{type(error).__name__}: {error}"
    err = capsys.readouterr().err
    lines = err.splitlines()
    if code != 2 or len(lines) != 1 or not lines[0].startswith("neuroevo: error: ") or "Traceback" in err:
        return "unclear", f"exit {code}: {err!r}"
    if out is not None and Path(out).exists():
        return "left a folder", lines[0]
    return "refused", lines[0]


def recipe_cases(recipe_path):
    """``(key, label, --set text, valid)`` for every key of the resolved recipe and every
    bad value of it."""
    setup = resolve(load_recipe(recipe_path))
    valid = {**VALID, **(BINARY_GENOMES_VALID if setup.task.genome == "binary" else {})}
    for section, table in setup.recipe.items():
        for key, value in table.items():
            kind = next(k for k in (bool, int, float, str, list) if isinstance(value, k))
            for label, text in {**BAD_VALUES, **BAD_FOR_KIND[kind]}.items():
                name = f"{section}.{key}"
                yield name, label, f"{name}={text}", label in valid.get(name, ())


def tally(cases, capsys, tmp_path):
    """Run ``(argv, key, valid)`` cases; ``{outcome: [description]}``."""
    counts = {}
    out = tmp_path / "out"
    for argv, key, valid in cases:
        kind, text = outcome(argv, capsys, out if "--resume" not in argv else None)
        shutil.rmtree(out, ignore_errors=True)  # what an accepted case made
        if kind == "refused" and key not in text:
            kind = "unclear"  # refused, but the line does not name the key
        if valid and kind in ("accepted", "refused"):
            # a valid value may still clash with another key (asaga's pm = 0 below its pm_low)
            kind = "valid accepted" if kind == "accepted" else "valid refused"
        counts.setdefault(kind, []).append(f"{' '.join(argv[2:])}: {text}")
    return counts


def assert_clean(counts):
    """No case but clean refusals and valid values; the counts by kind printed (pytest -s)."""
    print(f"\nfuzz: {sum(map(len, counts.values()))} cases, {({k: len(v) for k, v in sorted(counts.items())})}")
    bad = {kind: cases[:5] for kind, cases in counts.items()
           if kind not in ("refused", "valid accepted", "valid refused")}
    assert not bad, bad


@pytest.mark.slow  # every key of every recipe
@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_every_bad_recipe_value_is_one_line_naming_its_key(recipe, trap, capsys, tmp_path):
    out = str(tmp_path / "out")
    cases = [(["run", str(recipe), "--out", out, "--quiet", "--set", text], key, valid)
             for key, _, text, valid in recipe_cases(recipe)]
    counts = tally(cases, capsys, tmp_path)
    assert len(counts.get("refused", [])) > 0.8 * len(cases)
    assert_clean(counts)


def bad_recipe_files(tmp_path):
    """``(path, what the line must name)`` for recipe files that cannot be read as recipes."""
    good = RECIPES[0].read_text()
    files = {
        "directory": (None, "is a directory"),
        "latin1.toml": ("name = 'caf\xe9'\n".encode("latin-1"), "not UTF-8"),
        "binary.toml": (bytes(range(256)), "not UTF-8"),
        "task_string.toml": (b'task = "x"\n', "task must be a table"),
        "task_list.toml": (b"task = [1, 2]\n", "task must be a table"),
        "task_number.toml": (b"task = 5\n", "task must be a table"),
        "run_bool.toml": (b"run = true\n", "run must be a table"),
        "bad.toml": (b"[task\n", "not valid TOML"),
        "empty.toml": (b"", "task.name is required"),
        "extra_table.toml": (good.encode() + b"\n[extra]\n", "unknown table [extra]"),
    }
    for name, (content, key) in files.items():
        path = tmp_path / name
        if content is None:
            path.mkdir()
        else:
            path.write_bytes(content)
        yield str(path), key
    yield str(tmp_path / "missing.toml"), "no recipe at"


def flag_cases(tmp_path):
    """``(argv, the flag the line must name)`` for bad command-line arguments."""
    recipe = str(RECIPES[0])
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    out = ["--out", str(tmp_path / "out")]
    for seed in ("-1", str(2**64), str(2**63), "1.5", "", "abc", "1e3", "0x10"):
        yield ["run", recipe, "--seed", seed, *out], "--seed"
    for seeds in ("", "0-100000000", "5-3", "-1", "a", "0,,1", str(2**64), ",", "0-", "0-10000",
                  f"0-{2**64}", "1.5"):
        yield ["run", recipe, "--seeds", seeds, *out], "--seeds"
    for bad_out in ("", " ", str(a_file), str(a_file / "below"), "/dev/null", "/proc/neuroevo-run"):
        yield ["run", recipe, "--out", bad_out], "--out"
    for resume_extra in ([recipe], ["--seed", "1"], ["--seeds", "0-1"], ["--out", "x"], ["--one-at-a-time"]):
        yield ["run", "--resume", str(tmp_path), *resume_extra], "--resume"
    yield ["run", "--resume", ""], "--resume"
    yield ["run", "--resume", str(tmp_path / "nothing")], "no checkpoint.pt"
    yield ["run", "--resume", str(a_file)], "no checkpoint.pt"
    yield ["run", recipe, "--seed", "1", "--seeds", "0-1", *out], "--seeds"
    yield ["run", recipe, "--one-at-a-time", *out], "--one-at-a-time"
    yield ["run", *out], "RECIPE"
    yield ["run", recipe, "--bogus", *out], "--bogus"
    yield ["run", recipe, "extra", *out], "extra"
    yield ["walk", recipe], "walk"
    yield [], "command"
    for bad_set in ("x", "task", "task.=1", "nosection.x=1", "=1", "task.dt", ".dt=1"):
        yield ["run", recipe, "--set", bad_set, *out], "--set"
    yield ["run", recipe, "--set"], "--set"
    yield ["run", recipe, "--set", "task.name=[1, 2]", *out], "task.name"
    yield ["run", recipe, "--set", "optimizer.name=[1, 2]", *out], "optimizer.name"
    yield ["run", recipe, "--set", "task.nonsense=1", *out], "task.nonsense"
    for path, key in bad_recipe_files(tmp_path):
        yield ["run", path, *out], key


def test_every_bad_flag_and_recipe_file_is_one_line_naming_it(trap, capsys, tmp_path):
    cases = [(argv, key, False) for argv, key in flag_cases(tmp_path)]
    counts = tally(cases, capsys, tmp_path)
    assert_clean(counts)
    assert len(counts["refused"]) == len(cases)


# The issue's cases that are values of one key (the checkpoint cases: tests/test_checkpoints.py).
ISSUE_CASES = [
    ("single_pole", "task.name=[1, 2]"), ("single_pole", "optimizer.name=[1, 2]"),
    ("single_pole", "task.initial_angle=1e308"), ("double_pole", "task.initial_angle=1e308"),
    ("arm2_mga", "task.duration=inf"), ("arm2_mga", "task.duration=1e308"),
    ("arm2_mga", "task.duration=-1"), ("arm2_mga", "task.duration=0"),
    ("single_pole", "task.initial_angle=nan"), ("single_pole", "task.initial_angle=inf"),
    ("single_pole", "task.initial_angle=0.3"), ("double_pole", "task.initial_angle=0.27"),
    ("single_pole", "task.force_scale=inf"), ("single_pole", "task.force_scale=1e308"),
    ("single_pole", "task.dt=inf"), ("single_pole", "task.dt=1e308"),
    ("double_pole_standard", "task.cart_friction=inf"), ("double_pole_standard", "task.cart_friction=1e308"),
    ("double_pole_standard", "task.pole_friction=inf"), ("double_pole_standard", "task.pole_friction=1e308"),
    ("single_pole", "optimizer.mutation_scale=inf"), ("single_pole", "optimizer.mutation_scale=1e308"),
    ("double_pole_cmaes", "optimizer.sigma0=inf"), ("double_pole_cmaes", "optimizer.sigma0=1e308"),
    ("single_pole", "population.init_range=[false, true]"),
    ("single_pole", "population.init_range=[-1e308, 1e308]"),
    ("double_pole_random_search", "population.init_range=[5, -5]"),
]


def test_the_issues_recipe_cases_are_refused_naming_the_key(trap, capsys, tmp_path):
    cases = [(["run", str(RECIPES[0].parent / f"{recipe}.toml"), "--out", str(tmp_path / "out"),
               "--set", text], text.partition("=")[0], False) for recipe, text in ISSUE_CASES]
    counts = tally(cases, capsys, tmp_path)
    assert_clean(counts)
    assert len(counts["refused"]) == len(ISSUE_CASES)


def test_big_finite_float64_bounds_are_accepted(trap, capsys, tmp_path):
    """1e300 is finite: a float64 recipe may use it (float32's range is not the check)."""
    argv = ["run", str(RECIPES[0].parent / "single_pole.toml"), "--out", str(tmp_path / "out"),
            "--set", "optimizer.bounds=[-1e300, 1e300]", "--set", "population.init_range=[-1e300, 1e300]"]
    assert outcome(argv + ["--set", "task.dtype='float64'"], capsys, None)[0] == "accepted"
    argv[argv.index("--out") + 1] = str(tmp_path / "out32")
    kind, line = outcome(argv, capsys, tmp_path / "out32")
    assert kind == "refused" and "float32" in line and "not finite" not in line


def mutated(text, rng):
    """``text`` with one to three random edits: a character replaced, deleted or repeated."""
    chars = list(text)
    for _ in range(rng.randint(1, 3)):
        at = rng.randrange(len(chars))
        edit = rng.choice(("replace", "delete", "repeat"))
        if edit == "replace":
            chars[at] = rng.choice('=[]{}"., -+0123456789eainf\n#xtrue')
        elif edit == "delete":
            del chars[at]
        else:
            chars.insert(at, chars[at])
    return "".join(chars)


@pytest.mark.slow
@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_random_edits_of_a_recipe_file_are_refused_cleanly_or_accepted(recipe, trap, capsys, tmp_path):
    """Edits whose validity the test cannot know: whatever they give, no traceback and no
    unclear refusal."""
    rng = random.Random(recipe.stem)
    edited = tmp_path / "edited.toml"
    counts = {}
    for _ in range(300):
        edited.write_text(mutated(recipe.read_text(), rng))
        kind, text = outcome(["run", str(edited), "--out", str(tmp_path / "out"), "--quiet"],
                             capsys, tmp_path / "out")
        shutil.rmtree(tmp_path / "out", ignore_errors=True)
        counts.setdefault(kind, []).append(text)
    assert set(counts) <= {"refused", "accepted"}, {k: v[:3] for k, v in counts.items()}


def test_a_population_too_big_for_memory_is_refused_before_it_is_drawn(trap, capsys, tmp_path):
    argv = ["run", str(RECIPES[0].parent / "single_pole.toml"), "--out", str(tmp_path / "out"),
            "--set", "population.size=1000000", "--set", "task.hidden=4096"]
    kind, line = outcome(argv, capsys, tmp_path / "out")
    assert kind == "refused" and "population.size" in line
