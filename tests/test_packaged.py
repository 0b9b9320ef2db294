"""The compiled rollout's ahead-of-time packages (neuroevo/rollouts/packaged.py): a package is
built once, and a fresh process loads it with no trace (neither dynamo nor inductor imported)
and counts the same steps as the eager rollout; a package's name changes with everything its
code depends on; the packages live in inductor's cache folder."""
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from neuroevo import BatchedMLP
from neuroevo.rollouts import packaged
from neuroevo.rollouts.eager import balance_steps
from neuroevo.rollouts.packaged import package_folder, package_name
from plants import DoublePole, SinglePole

# a small single-pole population (3 hidden units, 2 steps a loop iteration: a quick compile),
# its steps balanced in the compiled rollout, and what the process had to import for them
ROLLOUT = """
import json, sys, torch
from neuroevo import BatchedMLP
from neuroevo.rollouts.engine import balance_steps_compiled
from plants import SinglePole

network = BatchedMLP(4, 3, 1, output_scale=10.0)
generator = torch.Generator().manual_seed(0)
genomes = torch.rand(64, network.n_weights, generator=generator) * 2 - 1
state0 = (torch.rand(64, 4, generator=generator) - 0.5) * 0.2
steps = balance_steps_compiled(SinglePole(), network, genomes, state0, 1499, compile=True, steps_per_call=2)
print(json.dumps({"steps": steps.tolist(), "traced": "torch._dynamo" in sys.modules,
                  "compiler": "torch._inductor" in sys.modules}))
"""


def test_the_packages_live_in_inductors_cache_folder(monkeypatch, tmp_path):
    from torch._inductor.runtime.cache_dir_utils import cache_dir

    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "cache"))
    assert package_folder() == Path(cache_dir()) / "neuroevo-packages" == tmp_path / "cache" / "neuroevo-packages"
    monkeypatch.delenv("TORCHINDUCTOR_CACHE_DIR")
    assert package_folder() == Path(cache_dir()) / "neuroevo-packages"


def test_a_package_is_named_by_everything_its_code_depends_on(monkeypatch, tmp_path):
    network, options = BatchedMLP(4, 3, 1), {"cpp.threads": 1}
    args = ((torch.zeros(16), torch.zeros(16)), torch.zeros(16, dtype=torch.bool))
    name = package_name("cart_pole", SinglePole(), network, (2, ()), args, options)
    assert name == package_name("cart_pole", SinglePole(), BatchedMLP(4, 3, 1), (2, ()), args, options)
    wider = ((torch.zeros(32), torch.zeros(32)), torch.zeros(32, dtype=torch.bool))
    doubled = ((torch.zeros(16, dtype=torch.float64),) * 2, torch.zeros(16, dtype=torch.bool))
    others = [package_name("cart_pole", SinglePole(l=0.6), network, (2, ()), args, options),
              package_name("cart_pole", DoublePole(), BatchedMLP(6, 3, 1), (2, ()), args, options),
              package_name("cart_pole", SinglePole(), BatchedMLP(4, 4, 1), (2, ()), args, options),
              package_name("cart_pole", SinglePole(), network, (5, ()), args, options),
              package_name("cart_pole", SinglePole(), network, (2, ()), wider, options),
              package_name("cart_pole", SinglePole(), network, (2, ()), doubled, options),
              package_name("cart_pole", SinglePole(), network, (2, ()), args, {"cpp.threads": 2})]
    assert len({name, *others}) == 1 + len(others)

    source = tmp_path / "plant.py"  # an edit of a source file the kernel depends on
    source.write_text("before")
    monkeypatch.setattr(packaged, "_source_files", lambda objects: [str(source)])
    before = package_name("cart_pole", SinglePole(), network, (2, ()), args, options)
    source.write_text("after")
    assert package_name("cart_pole", SinglePole(), network, (2, ()), args, options) != before


def test_a_kernel_that_cannot_be_named_by_its_code_gets_no_package():
    """A plant class without a source file (one defined in a notebook), or with an attribute
    that is not a plain value: such a kernel is compiled with torch.compile in each process."""
    nowhere = type("Nowhere", (SinglePole,), {"__module__": "not_a_module"})
    held = SinglePole()
    held.table = torch.zeros(3)
    args = (torch.zeros(16),)
    assert package_name("cart_pole", nowhere(), BatchedMLP(4, 3, 1), (2, ()), args, {}) is None
    assert package_name("cart_pole", held, BatchedMLP(4, 3, 1), (2, ()), args, {}) is None


@pytest.mark.slow  # compiles
def test_a_fresh_process_loads_the_package_without_tracing_and_counts_the_eager_steps(tmp_path):
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(tmp_path / "cache"), "NEUROEVO_COMPILE": "1"}

    def rollout():
        done = subprocess.run([sys.executable, "-c", ROLLOUT], env=env, capture_output=True, text=True,
                              timeout=900)
        assert done.returncode == 0, done.stderr
        return json.loads(done.stdout.splitlines()[-1])

    built = rollout()
    packages = sorted((tmp_path / "cache" / "neuroevo-packages").iterdir())
    assert [p.suffix for p in packages] == [".pt2"]
    loaded = rollout()
    assert sorted((tmp_path / "cache" / "neuroevo-packages").iterdir()) == packages  # none built
    assert built["traced"] and not loaded["traced"] and not loaded["compiler"]

    network = BatchedMLP(4, 3, 1, output_scale=10.0)
    generator = torch.Generator().manual_seed(0)
    genomes = torch.rand(64, network.n_weights, generator=generator) * 2 - 1
    state0 = (torch.rand(64, 4, generator=generator) - 0.5) * 0.2
    eager = balance_steps(SinglePole(), lambda s: network(genomes, s).squeeze(-1), state0, 1499)
    assert loaded["steps"] == built["steps"] == eager.tolist()
    assert len(set(eager.tolist())) > 10  # the failures spread out
