"""torchrun with 2 gloo processes on localhost: a sharded run (of a recurrent controller, and of a
Gymnasium policy with its observation statistics), a
sharded resume after one rank failed (ASAGA on system identification), and a seed study spread
over the ranks (the MLP on the single pole), each ending exactly as in one process; and, in this
process, the slices, the population fingerprint and the refusals. Each launch starts three
processes, so the launches are few and every test's run is small, with no figures drawn."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from neuroevo import cli, distributed
from neuroevo.distributed import RankFailure, fingerprint, shard_bounds, sharded_fitness
from neuroevo.recipe import RecipeError

pytestmark = pytest.mark.slow  # torchrun launches

RECIPES = Path(__file__).parent.parent / "recipes"
FAULT = Path(__file__).parent / "distributed_fault.py"
SINGLE_POLE = [str(RECIPES / "single_pole.toml"), "--quiet", *sum((["--set", s] for s in (
    "task.max_steps=2000", "task.figure_steps=20", "population.size=21", "run.generations=5",
    "run.figures=false")), [])]
ASAGA = [str(RECIPES / "sysid_asaga.toml"), "--quiet", *sum((["--set", s] for s in (
    "population.size=21", "run.checkpoint_every=1", "run.figures=false")), [])]
RECURRENT = [str(RECIPES / "double_pole_nonmarkov_recurrent_mga.toml"), "--quiet", *sum((
    ["--set", s] for s in ("task.max_steps=2000", "task.eval_steps=200", "population.size=13",
                           "run.generations=3", "run.figures=false")), [])]


@pytest.fixture
def torchrun(tmp_path_factory):
    """``torchrun(*args)``: launch 2 processes (gloo, a free port: never two tests on one) and
    wait for them. torch elastic's logs go to a folder of this test's own, apart from the run
    folders (a study folder holds nothing else), instead of a new folder in the system's
    temporary directory, which torchrun leaves behind."""
    logs = tmp_path_factory.mktemp("torchelastic")

    def launch(*args):
        command = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node=2",
                   "--rdzv-backend=c10d", "--rdzv-endpoint=localhost:0", f"--log-dir={logs}",
                   *map(str, args)]
        return subprocess.run(command, capture_output=True, text=True, timeout=180,
                              env={**os.environ, "OMP_NUM_THREADS": "1"})
    return launch


def test_shard_bounds_cover_the_population_once_in_rank_order():
    for size, ranks in [(20, 2), (21, 2), (7, 3), (2, 4), (100, 8)]:
        rows = [row for rank in range(ranks) for row in range(*shard_bounds(size, ranks, rank))]
        assert rows == list(range(size))


def test_the_fingerprint_tells_populations_apart_to_the_last_bit():
    real = torch.rand(21, 61, generator=torch.Generator().manual_seed(0))
    assert fingerprint(real) == fingerprint(real.clone())
    nudged = real.clone()
    nudged[20, 60] = torch.nextafter(nudged[20, 60], torch.tensor(2.0))
    swapped = real[[1, 0, *range(2, 21)]]
    assert len({fingerprint(real), fingerprint(nudged), fingerprint(swapped)}) == 3
    bits = torch.zeros(5, 37, dtype=torch.bool)
    assert fingerprint(bits) != fingerprint(bits.index_fill(1, torch.tensor([3]), True))


def test_ranks_whose_populations_differ_stop(monkeypatch):
    """Rank 0 of a faked pair whose rank 1 reports another population's fingerprint."""
    def all_gather(out, mine):
        out[0].copy_(mine)
        out[1].copy_(mine)
        out[1][-2] += 1
    monkeypatch.setattr(distributed, "world", lambda: (0, 2))
    monkeypatch.setattr(distributed.dist, "all_gather", all_gather)
    with pytest.raises(RankFailure, match="populations differ in generation 4"):
        sharded_fitness(lambda p: p.sum(1), torch.ones(6, 2), "in generation 4")


@pytest.mark.parametrize("failing_rank", [None, 0, 1])
def test_a_rank_that_cannot_start_stops_every_rank(failing_rank, monkeypatch):
    """Rank 0 of a faked pair: every rank learns that one could not start (it would otherwise
    wait for that rank in the run's first collective); the rank with the bad input refuses it
    as one process would."""
    def all_gather_object(out, mine):
        out[:] = [mine, "CheckpointError: not a checkpoint" if failing_rank == 1 else mine]
    monkeypatch.setattr(distributed, "world", lambda: (0, 2))
    monkeypatch.setattr(distributed.dist, "all_gather_object", all_gather_object)

    def start():
        if failing_rank == 0:
            raise RecipeError("task.name is required")
        return "run"
    if failing_rank is None:
        assert distributed.agreed(start, "starting the run") == "run"
        return
    expected = {0: (RecipeError, "task.name is required"),
                1: (RankFailure, "rank 1 of 2 failed starting the run: CheckpointError: not a checkpoint")}
    with pytest.raises(expected[failing_rank][0], match=expected[failing_rank][1]):
        distributed.agreed(start, "starting the run")


def test_an_optimizer_that_needs_the_gradient_is_refused_under_sharding():
    population = torch.zeros(4, 3, requires_grad=True)
    with pytest.raises(RecipeError, match="needs the gradient of the fitness"):
        sharded_fitness(lambda p: p.sum(1), population)


@pytest.fixture(scope="module")
def one_process_study(tmp_path_factory):
    """Seeds 0-2 of SINGLE_POLE in this process (each ends exactly as that seed run alone:
    tests/test_study.py)."""
    folder = tmp_path_factory.mktemp("one_process_study")
    assert cli.main(["run", *SINGLE_POLE, "--seeds", "0-2", "--out", str(folder)]) == 0
    return folder


def test_two_processes_end_exactly_as_one(torchrun, tmp_path, same_end):
    """The population's rows sharded over the ranks; with a recurrent controller each rank's
    rows start from their own zero memory (neuroevo.recurrent)."""
    assert cli.main(["run", *RECURRENT, "--out", str(tmp_path / "one")]) == 0
    done = torchrun("-m", "neuroevo", "run", *RECURRENT, "--out", tmp_path / "two")
    assert done.returncode == 0, done.stderr
    same_end(tmp_path / "two", tmp_path / "one")
    assert json.loads(done.stdout[done.stdout.index("{"):done.stdout.index("}") + 1])["generations"] == 3
    assert done.stdout.count("run folder:") == 1  # rank 0 alone reports


def test_a_failing_rank_stops_the_job_and_a_resume_ends_as_one_process(torchrun, tmp_path, same_end,
                                                                        outcome):
    """ASAGA evaluates twice a generation (parents, then offspring), each sharded: rank 1 fails
    on its 8th evaluation, the offspring of generation 3."""
    assert cli.main(["run", *ASAGA, "--set", "run.generations=5", "--out", str(tmp_path / "one")]) == 0
    folder = tmp_path / "two"
    failed = torchrun(FAULT, 1, 8, "run", *ASAGA, "--set", "run.generations=5", "--out", folder)
    assert failed.returncode != 0
    assert ("neuroevo: error: rank 1 of 2 failed in generation 3: PlantFailure: the plant "
            "diverged") in failed.stderr
    checkpoint = torch.load(folder / "checkpoint.pt", weights_only=True)  # generations 0-2, intact
    assert checkpoint["history"] == outcome(tmp_path / "one")[2][:3]
    assert not (folder / "summary.json").exists()

    resumed = torchrun("-m", "neuroevo", "run", "--resume", folder, "--quiet")
    assert resumed.returncode == 0, resumed.stderr
    same_end(folder, tmp_path / "one")


def test_a_seed_study_spread_over_two_processes_ends_as_in_one(torchrun, one_process_study, tmp_path,
                                                               same_end):
    """Rank 0 runs seeds 0 and 2 together in one batch, rank 1 seed 1."""
    done = torchrun("-m", "neuroevo", "run", *SINGLE_POLE, "--seeds", "0-2", "--out", tmp_path)
    assert done.returncode == 0, done.stderr
    for seed in range(3):
        same_end(tmp_path / f"seed-{seed}", one_process_study / f"seed-{seed}")
    one, two = (json.loads((folder / "study.json").read_text())
                for folder in (one_process_study, tmp_path))
    assert two["processes"] == 2 and one["processes"] == 1
    for table in (one["table"], two["table"]):
        table.pop("wall_time_s")
    assert two["table"] == one["table"] and len({run["best_fitness"] for run in two["runs"]}) > 1
    assert done.stdout.count("study folder:") == 1


def test_a_gymnasium_run_split_over_two_processes_ends_exactly_as_one(torchrun, tmp_path, same_end):
    """7 policies (rows 0-3 on rank 0, 4-6 on rank 1) of 2 episodes each, observations
    standardized, the fittest's 3 test episodes shared (2 on rank 0, 1 on rank 1): the fitness
    transform of the whole population's returns, the statistics pooled from every row's
    moments and each generation's test return (in the history) are the one-process run's, to
    the bit."""
    args = [str(RECIPES / "gym_pendulum_mga.toml"), "--quiet", *sum((["--set", s] for s in (
        "task.max_episode_steps=40", "task.episodes=2", "task.test_episodes=3", "population.size=7",
        "run.checkpoint_every=1", "run.stop_on_success=false",
        "run.generations=3", "run.figures=false")), [])]
    assert cli.main(["run", *args, "--out", str(tmp_path / "one")]) == 0
    done = torchrun("-m", "neuroevo", "run", *args, "--out", tmp_path / "two")
    assert done.returncode == 0, done.stderr
    same_end(tmp_path / "two", tmp_path / "one")
    ends = [torch.load(tmp_path / f / "checkpoint.pt", weights_only=True)["task"]["normalizer"]
            for f in ("one", "two")]
    assert ends[0]["count"] == ends[1]["count"] == 3 * 7 * 2 * 40  # 3 generations of 14 copies
    assert torch.equal(ends[0]["mean"], ends[1]["mean"]) and torch.equal(ends[0]["var"], ends[1]["var"])
