"""Recipes are code where they name code; a run folder's files are data. A recipe the user
passes may import the policy module it names; --resume and replay, which read a recipe from a
folder or a best.pt, import nothing unless --trust-code says so. Every file replay reads is
checked (kind, keys, shapes, finite values) before use, with one line on failure."""
import pickle
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from neuroevo import cli
from test_gymnasium import recipe

POLICY_MODULE = """
from pathlib import Path
from torch import nn
Path(__file__).with_name("imported").touch()  # a trace of being imported

def small(n_obs, n_out):
    return nn.Sequential(nn.Linear(n_obs, 2), nn.Tanh(), nn.Linear(2, n_out))
"""
@pytest.fixture
def module_dir(tmp_path, monkeypatch):
    """A folder on sys.path holding ``trace_policy.py``, which leaves a file named ``imported``
    beside it when imported."""
    folder = tmp_path / "code"
    folder.mkdir()
    (folder / "trace_policy.py").write_text(POLICY_MODULE)
    monkeypatch.syspath_prepend(str(folder))
    yield folder
    sys.modules.pop("trace_policy", None)


def forget(module_dir):
    """As a new process would be: the module not imported, its trace gone."""
    sys.modules.pop("trace_policy", None)
    (module_dir / "imported").unlink(missing_ok=True)


def policy(name, module=""):
    """``--set`` arguments for a gymnasium recipe's policy and its module."""
    return ["--set", f"task.policy={name!r}", "--set", f"task.module={module!r}"]


def run_folder(tmp_path, name="module", module="trace_policy:small"):
    """A finished CartPole run (tests/test_gymnasium.py's recipe) with the policy ``name``."""
    folder = tmp_path / f"run-{name}"
    argv = ["run", str(recipe(tmp_path, "CartPole-v1", 20)), "--out", str(folder), "--quiet"]
    assert cli.main([*argv, *policy(name, module if name == "module" else "")]) == 0
    return folder


def one_line(code, capsys, *words):
    err = capsys.readouterr().err
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1 and lines[0].startswith("neuroevo: error: "), err
    assert "Traceback" not in err and "weights_only" not in err
    for word in words:
        assert word in lines[0], lines[0]


def test_a_passed_recipe_imports_its_module_but_resume_and_replay_need_trust(module_dir, tmp_path, capsys):
    folder = run_folder(tmp_path)
    assert (module_dir / "imported").exists()  # the recipe the user passed: imported
    for argv in (["run", "--resume", str(folder), "--set", "run.generations=3", "--quiet"],
                 ["replay", str(folder), "--episodes", "1"]):
        forget(module_dir)
        one_line(cli.main(argv), capsys, "task.module", "trace_policy:small", "--trust-code")
        assert not (module_dir / "imported").exists() and "trace_policy" not in sys.modules
        assert cli.main([*argv, "--trust-code"]) == 0
        assert (module_dir / "imported").exists()


def test_a_best_pt_edited_to_name_a_module_imports_nothing(module_dir, tmp_path, capsys):
    """best.pt is plain data that passes weights_only=True: naming a module in it must not make
    replay import that module."""
    folder = run_folder(tmp_path, "mlp")
    forget(module_dir)
    best = torch.load(folder / "best.pt", weights_only=True)
    best["recipe"]["task"].update(policy="module", module="trace_policy:small")
    torch.save(best, folder / "best.pt")
    one_line(cli.main(["replay", str(folder)]), capsys, "trace_policy:small", "--trust-code")
    assert not (module_dir / "imported").exists() and "trace_policy" not in sys.modules


def test_an_env_id_naming_a_module_is_code_too(tmp_path, capsys):
    folder = run_folder(tmp_path, "mlp")
    best = torch.load(folder / "best.pt", weights_only=True)
    best["recipe"]["task"]["env_id"] = "trace_env:Thing-v0"
    torch.save(best, folder / "best.pt")
    one_line(cli.main(["replay", str(folder)]), capsys, "task.env_id", "trace_env:Thing-v0")


class Payload:
    """A pickle that would create a file when unpickled."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (Path(self.marker),))


def edited(key, value):
    def edit(best):
        best[key] = value(best) if callable(value) else value
        return best
    return edit


BEST_CASES = {
    "cut short": (lambda data: data[:len(data) // 2], None, "not a readable"),
    "empty": (lambda data: b"", None, "not a readable"),
    "another program's file": (lambda data: b"PK\x03\x04" + bytes(200), None, "not a readable"),
    "a list": (None, lambda best: [best], "not a gymnasium run's best.pt"),
    "missing recipe": (None, lambda best: {k: v for k, v in best.items() if k != "recipe"}, "not a gymnasium run's best.pt"),
    "a cart-pole recipe": (None, edited("recipe", lambda b: {**b["recipe"], "task": {"name": "cart_pole"}}), "replay plays gymnasium"),
    "genome too short": (None, edited("genome", lambda b: b["genome"][:3]), "genes"),
    "genome 2-D": (None, edited("genome", lambda b: b["genome"][None]), "genome"),
    "genome NaN": (None, edited("genome", lambda b: b["genome"] * float("nan")), "genome"),
    "genome float64": (None, edited("genome", lambda b: b["genome"].double()), "genome"),
    "policy state a list": (None, edited("policy_state", []), "policy state"),
    "normalizer of another size": (None, edited("policy_state", {"normalizer": {"count": 3, "mean": torch.zeros(2, dtype=torch.float64), "var": torch.ones(2, dtype=torch.float64)}}), "shape"),
    "normalizer count -1": (None, edited("policy_state", {"normalizer": {"count": -1, "mean": torch.zeros(4, dtype=torch.float64), "var": torch.ones(4, dtype=torch.float64)}}), "count"),
    "a recipe value out of range": (None, edited("recipe", lambda b: {**b["recipe"], "task": {**b["recipe"]["task"], "hidden": -3}}), "task.hidden"),
}


@pytest.mark.parametrize("case", BEST_CASES, ids=str)
def test_a_damaged_or_foreign_best_pt_is_refused_in_one_line(case, tmp_path, capsys):
    folder = run_folder(tmp_path, "mlp")
    raw, payload, words = BEST_CASES[case]
    path = folder / "best.pt"
    if raw is not None:
        path.write_bytes(raw(path.read_bytes()))
    else:
        torch.save(payload(torch.load(path, weights_only=True)), path)
    one_line(cli.main(["replay", str(folder)]), capsys, str(path), words)


def test_a_pickled_best_pt_never_runs(tmp_path, capsys):
    folder = run_folder(tmp_path, "mlp")
    marker = tmp_path / "unpickled"
    (folder / "best.pt").write_bytes(pickle.dumps({"genome": Payload(marker)}))
    one_line(cli.main(["replay", str(folder)]), capsys, "best.pt")
    assert not marker.exists()


@pytest.mark.parametrize("argv,words", [
    (["--epsiodes", "3"], "unrecognized arguments: --epsiodes"),
    (["--episodes", "0"], "--episodes"), (["--episodes", str(10**9)], "--episodes"),
    (["--episodes", "two"], "--episodes"), (["--seed", "-1"], "--seed"),
    (["--seed", str(2**64)], "--seed"), (["--epi", "3"], "--epi"), (["extra"], "extra"),
])
def test_replay_arguments_are_strict(argv, words, tmp_path, capsys):
    folder = run_folder(tmp_path, "mlp")
    one_line(cli.main(["replay", str(folder), *argv]), capsys, words)


def test_help_says_that_a_recipe_may_name_code(capsys):
    with pytest.raises(SystemExit):
        cli.main(["run", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    assert textwrap.shorten("A recipe is code where it names code", 200) in text and "--trust-code" in text


BAD_POLICIES = """
def number(n_obs, n_out):
    return 3

def raises(n_obs, n_out):
    raise RuntimeError("no network for you")

def no_parameters(n_obs, n_out):
    from torch import nn
    return nn.Tanh()
"""


@pytest.mark.parametrize("function,words", [("number", "must return a torch.nn.Module"),
                                            ("raises", "raised RuntimeError: no network for you"),
                                            ("no_parameters", "floating parameters"),
                                            ("missing", "must name a function")])
def test_a_module_policy_that_is_not_a_network_is_one_line(function, words, tmp_path, capsys, monkeypatch):
    (tmp_path / "bad_policies.py").write_text(BAD_POLICIES)
    monkeypatch.syspath_prepend(str(tmp_path))
    argv = ["run", str(recipe(tmp_path, "CartPole-v1", 20)), "--out", str(tmp_path / "out"),
            *policy("module", f"bad_policies:{function}")]
    one_line(cli.main(argv), capsys, "task.module", words)
    assert not (tmp_path / "out").exists()
    sys.modules.pop("bad_policies", None)


def test_an_env_whose_module_fails_to_import_is_one_line(tmp_path, capsys, monkeypatch):
    """An env whose entry point needs a package that is not installed (an optional extra)."""
    (tmp_path / "needs_extra.py").write_text("import a_package_that_is_not_installed\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    import gymnasium
    gymnasium.register("NeedsExtra-v0", entry_point="needs_extra:Env")
    try:
        one_line(cli.main(["run", str(recipe(tmp_path, "NeedsExtra-v0")), "--out", str(tmp_path / "out")]),
                 capsys, "task.env_id", "a_package_that_is_not_installed")
    finally:
        gymnasium.registry.pop("NeedsExtra-v0")
