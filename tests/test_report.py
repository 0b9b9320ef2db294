"""neuroevo.report: the one quartile convention (linear interpolation between the sorted
values, checked against hand-computed values) and the one markdown table writer."""
import json
import math
import statistics
from pathlib import Path

import numpy as np
import pytest

from neuroevo.report import (Quartiles, cell, markdown_table, median, quartiles, seed_text, spread,
                             table_lines, table_row)
from neuroevo.study import merit_table, parse_seeds


def test_quartiles_interpolate_linearly_at_odd_and_even_sizes():
    # five values: positions 1, 2, 3 of 0..4 fall on values
    assert quartiles([5.0, 1.0, 4.0, 2.0, 3.0]) == (2.0, 3.0, 4.0)
    # four values: positions 0.75, 1.5, 2.25
    assert quartiles([4, 1, 3, 2]) == (1.75, 2.5, 3.25)
    # two values: 1/4 and 3/4 of the way
    assert quartiles([0.0, 8.0]) == (2.0, 4.0, 6.0)
    # six values: positions 1.25, 2.5, 3.75
    assert quartiles([10, 20, 30, 40, 50, 60]) == (22.5, 35.0, 47.5)
    # three values: positions 0.5, 1, 1.5
    assert quartiles([3, 1, 2]) == (1.5, 2, 2.5)


def test_one_value_is_its_own_quartiles_and_none_is_refused():
    assert quartiles([7.5]) == (7.5, 7.5, 7.5)
    assert quartiles(iter([3])) == (3, 3, 3)  # any iterable
    with pytest.raises(ValueError, match="no values"):
        quartiles([])


def test_quartiles_are_named_and_list_as_the_result_files_do():
    q = quartiles([1, 2, 3, 4])
    assert isinstance(q, Quartiles) and (q.q25, q.median, q.q75) == (1.75, 2.5, 3.25)
    assert list(q) == [1.75, 2.5, 3.25]  # [q25, median, q75], as json.dumps writes it
    assert median([4, 1, 3, 2]) == 2.5 and median([9, 1, 5]) == 5


def test_the_convention_is_the_inclusive_one_numpy_linear_and_not_the_exclusive_one():
    values = [0.3, 1.0, 7.0, 2.0, 2.5, 11.0, -4.0]
    assert list(quartiles(values)) == pytest.approx(np.percentile(values, [25, 50, 75]).tolist())
    exclusive = statistics.quantiles(values, n=4)  # statistics' default: wider
    assert quartiles(values).q25 > exclusive[0] and quartiles(values).q75 < exclusive[2]


def test_the_study_table_takes_its_quartiles_from_here():
    values = [0.3, 1.0, 7.0, 2.0, 2.5, 0.1]
    row = merit_table([{"x": v} for v in values])["x"]
    assert (row["q25"], row["median"], row["q75"]) == quartiles(values)
    assert merit_table([{"x": 4.0}])["x"] == {"median": 4.0, "q25": 4.0, "q75": 4.0, "n": 1}


def test_cells_and_spreads_format_as_the_readme_tables():
    assert cell(13300) == "13,300" and cell(None) == "" and cell(None, missing="never") == "never"
    assert cell(0.123456, ".3g") == "0.123" and cell(2.0, lambda x: f"<{x}>") == "<2.0>"
    assert spread(Quartiles(11300, 13300, 15600)) == "13,300 [11,300, 15,600]"
    assert spread(quartiles([3, 4, 5]), ".3g") == "4 [3.5, 4.5]"
    assert spread((115.75, 131.5, 151.0), "g") == "131.5 [115.75, 151]"
    assert spread((1.0, math.inf, math.nan), ".2f") == "inf [1.00, nan]"


def test_markdown_table_has_a_header_a_rule_and_a_line_a_row():
    assert table_row(["a", 1, None]) == "| a | 1 | None |"
    assert table_lines(["a", "b"], [[1, 2]]) == ["| a | b |", "| --- | --- |", "| 1 | 2 |"]
    assert markdown_table(["a", "b"], [[1, 2], [3, ""]]) == "| a | b |\n| --- | --- |\n| 1 | 2 |\n| 3 |  |\n"
    assert markdown_table(["only"], []) == "| only |\n| --- |\n"


def test_seed_text_is_what_parse_seeds_reads_back():
    for seeds in ([0, 1, 2, 3], [1, 5, 7], [5], [2, 3, 9]):
        assert parse_seeds(seed_text(seeds)) == seeds
    assert seed_text([3, 1, 2]) == "1-3" and seed_text([1, 5, 7]) == "1,5,7"


def test_the_functions_benchmark_takes_seeds_as_neuroevo_run_does_and_prints_a_table(capsys, tmp_path):
    from neuroevo.benchmarks import functions
    from neuroevo.docs_tools.results import load_result

    functions.main(["--seeds", "3,5", "--generations", "2", "--result", str(tmp_path / "r.json")])
    lines = capsys.readouterr().out.splitlines()
    written = load_result(tmp_path / "r.json")
    assert [table_row(row) for row in written["rows"]] == lines[4:4 + 2 * len(functions.PROBLEMS)]
    assert lines[0].startswith("best fitness over seeds 3,5 (2 runs), 2 generations")
    assert lines[2:4] == ["| problem | algorithm | median | q25 | q75 | wins |", "| --- | --- | --- | --- | --- | --- |"]
    onemax = {a: [functions.best_fitness(a, "onemax", seed, 2) for seed in (3, 5)] for a in ("sga", "mga")}
    q, wins = quartiles(onemax["sga"]), sum(s > m for s, m in zip(onemax["sga"], onemax["mga"]))
    assert lines[4] == table_row(["OneMax, 64 bits", "SGA", *(f"{x:.4g}" for x in (q.median, q.q25, q.q75)), wins])
    assert len(lines) == 5 + 2 * len(functions.PROBLEMS) and lines[-1].startswith("wrote the result file")


@pytest.mark.slow  # three studies
def test_the_sysid_benchmark_tabulates_its_three_studies_below_the_true_and_nearest_strings(tmp_path, capsys):
    from neuroevo.benchmarks import sysid
    from neuroevo.docs_tools.results import load_result

    sysid.main(["--seeds", "0-1", "--generations", "2", "--out", str(tmp_path / "runs"),
                "--result", str(tmp_path / "r.json")])
    rows = load_result(tmp_path / "r.json")["rows"]
    assert [row[0] for row in rows] == ["true", "nearest representable", *sysid.ALGORITHMS]
    assert rows[0][1:7] == ["0.750", "-0.371", "-0.250", "0.250", "1.000", "1.000"]
    assert rows[1][2] == "-0.375" and float(rows[1][8]) > 1  # the paper's 7-bit p2, and its fitness
    for name, recipe in sysid.ALGORITHMS.items():
        runs = json.loads((tmp_path / "runs" / recipe.removesuffix(".toml") / "study.json").read_text())["runs"]
        p1 = quartiles([run["estimate"]["p1"] for run in runs])
        row = rows[[r[0] for r in rows].index(name)]
        assert row[1] == f"{p1.median:.3f} [{p1.q25:.3f}, {p1.q75:.3f}]"
        assert row[-1] == str(runs[0]["evaluations"]) == ("400" if name.startswith("ASAGA") else "200")
    assert "| MGA |" in capsys.readouterr().out


def test_the_command_timing_benchmarks_run_what_they_say_and_tabulate_the_least_time(monkeypatch, tmp_path):
    """benchmarks.auto_rollout and benchmarks.everyday, with the commands' seconds stood in for:
    which commands run, in which environment, in which order, and the table's arithmetic."""
    from neuroevo.benchmarks import auto_rollout, everyday
    from neuroevo.docs_tools.results import load_result

    calls = []

    def seconds(argv, **environment):
        calls.append((argv[3:], environment))
        return 10.0 + len(calls)  # each call one second slower than the one before

    monkeypatch.setattr(auto_rollout, "command_seconds", seconds)
    auto_rollout.main(["--cases", "single_pole:20:2", "--repeats", "2", "--result", str(tmp_path / "a.json")])
    rollouts = [next(arg for arg in argv if arg.startswith("task.rollout=")) for argv, _ in calls]
    assert rollouts == ["task.rollout=compiled", "task.rollout=eager", "task.rollout=compiled",
                        "task.rollout=eager", "task.rollout=compiled"]  # the cache filled first, then alternated
    assert all(env == {"NEUROEVO_COMPILE": "1"} and "population.size=20" in argv for argv, env in calls)
    row = load_result(tmp_path / "a.json")["rows"][0]
    assert row == ["single_pole.toml", "20", "2", "40", "12.0", "13.0", "1.08"]  # least of 12, 14; of 13, 15
    calls.clear()
    monkeypatch.setattr(everyday, "command_seconds", seconds)
    everyday.main(["--repeats", "2", "--result", str(tmp_path / "e.json")])
    caches = [env.get("TORCHINDUCTOR_CACHE_DIR", "").rsplit("/", 1)[-1] or env for _, env in calls[:6]]
    assert caches == ["cache-0", "cache-0", {"NEUROEVO_COMPILE": "0"}, "cache-1", "cache-0", {"NEUROEVO_COMPILE": "0"}]
    rows = load_result(tmp_path / "e.json")["rows"]
    assert [row[1] for row in rows] == ["empty", "filled", "none (`NEUROEVO_COMPILE=0`)"] * 2
    assert rows[0][2] == "11.0, 14.0" and "population.size=20" in rows[3][0]


def test_the_fresh_clone_benchmark_times_setup_then_test_with_empty_caches(monkeypatch, tmp_path):
    """benchmarks.fresh_clone, with the clone and the two commands stood in for: `make setup`
    then `make test`, in the clone, each with an empty cache of its own; the sum and pytest's
    summary in the table; an output without a summary is an error."""
    from neuroevo.benchmarks import fresh_clone
    from neuroevo.docs_tools.results import load_result

    clones, calls = [], []
    monkeypatch.setattr(fresh_clone, "clone_head", lambda folder: (clones.append(Path(folder) / "c") or clones[-1], "c1" * 20))

    def output(argv, cwd, **environment):
        calls.append((argv, Path(cwd), environment))
        return (50.0, "ok") if argv == ["make", "setup"] else \
            (300.25, "....\n1039 passed, 5 skipped, 59 warnings in 298.00s (0:04:58)\n")

    monkeypatch.setattr(fresh_clone, "command_output", output)
    fresh_clone.main(["--result", str(tmp_path / "f.json")])
    (clone,) = clones
    assert [argv for argv, _, _ in calls] == [["make", "setup"], ["make", "test"]]
    assert all(cwd == clone for _, cwd, _ in calls)
    (_, _, setup_env), (_, _, test_env) = calls
    assert Path(setup_env["PIP_CACHE_DIR"]).parent == clone.parent and list(test_env) == ["TORCHINDUCTOR_CACHE_DIR"]
    result = load_result(tmp_path / "f.json")
    assert result["code_version"] == "c1" * 20  # the clone's commit, which the commands ran
    rows = result["rows"]
    assert rows[1][1:] == ["300.2", "1039 passed, 5 skipped, 59 warnings"] and rows[2][1] == "350.2"
    with pytest.raises(ValueError, match="no pytest summary"):
        fresh_clone.pytest_outcome("1 error during collection\n")


def test_a_timed_command_runs_in_its_folder_with_its_environment_and_a_failure_keeps_its_output(tmp_path):
    """benchmarks.timing.command_output: the command's folder and added variables, its stdout
    and stderr together; a failing command raises with what it printed."""
    import subprocess
    import sys

    from neuroevo.benchmarks.timing import command_output

    script = "import os, sys; print(os.getcwd()); print(os.environ['NEUROEVO_PROBE'], file=sys.stderr)"
    seconds, output = command_output([sys.executable, "-c", script], tmp_path, NEUROEVO_PROBE="probe")
    assert seconds > 0 and sorted(output.split()) == sorted([str(tmp_path), "probe"])  # two streams: any order
    with pytest.raises(subprocess.CalledProcessError) as failure:
        command_output([sys.executable, "-c", "print('last words'); raise SystemExit(3)"])
    assert failure.value.returncode == 3 and failure.value.output == "last words\n"
