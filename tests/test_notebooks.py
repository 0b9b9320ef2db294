"""Every numbered notebook runs top to bottom in a clean kernel at the small budget, from
notebooks/ (as `make notebooks` runs them), shows its plots, and computes what it says."""
import json
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

from neuroevo.analysis.studies import BUDGET_ENV

pytestmark = pytest.mark.slow  # a kernel and a small study per notebook

NOTEBOOKS = Path(__file__).resolve().parent.parent / "notebooks"
NAMES = ["00_quickstart", "01_system_identification", "02_cart_pole", "03_robot_arm_mga_vs_bp",
         "04_what_mga_changes", "05_gymnasium", "06_memory"]
# A last cell appended to each notebook prints these values of its namespace as JSON.
PROBES = {
    "00_quickstart": "{'first': history[0].best, 'last': history[-1].best, 'runs': str(LOG_DIR.parent)}",
    "01_system_identification": (
        "{'runs': str(RUNS), 'rows': [row[0] for row in rows],"
        " 'generations': {name: [len(r['history']) for r in rs] for name, rs in runs.items()}}"),
    "02_cart_pole": (
        "{'runs': str(RUNS), 'rows': len(rows), 'seeds': [len(rs) for rs in runs.values()],"
        " 'states': [len(s[0]) for _, s in trajectories.values()]}"),
    "03_robot_arm_mga_vs_bp": (
        "{'runs': str(OUT.parent), 'rows': [(r['arm'], r['case'], r['method'], r.get('updates')) for r in rows]}"),
    "04_what_mga_changes": (
        "{'runs': str(RUNS), 'conditions': len(studies),"
        " 'capped': {label: sum(h['n_capped'] for r in rs for h in r['history']) for label, rs in ablation.items()},"
        " 'pm': {label: sorted({h['pm'] for r in rs for h in r['history']}) for label, rs in ablation.items()}}"),
    "05_gymnasium": (
        "{'runs': str(RUNS), 'by_hand': len(returns), 'seeds': [r['summary']['seed'] for r in runs],"
        " 'replayed': played['mean_return'], 'reported': runs[0]['summary']['test_return']}"),
    "06_memory": (
        "{'runs': str(RUNS), 'seeds': [r['summary']['seed'] for r in runs],"
        " 'shapes': [list(a.shape) for a in (states, memory, observed, *estimates.values())],"
        " 'r2': [len(r2_memory), len(r2_inputs)], 'grid': list(grid.shape)}"),
}


def execute(name, monkeypatch, tmp_path):
    """Run notebook ``name`` at the small budget; its executed cells and its probe's values.
    The kernel's temporary directory is ``tmp_path``, so the small budget's runs (a new
    temporary folder, `runs_folder`) are made there."""
    monkeypatch.setenv(BUDGET_ENV, "small")
    monkeypatch.setenv("NEUROEVO_COMPILE", "0")  # short rollouts: no compile to wait for
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    notebook = nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4)
    notebook.cells.append(nbformat.v4.new_code_cell(f"import json\nprint(json.dumps({PROBES[name]}))"))
    NotebookClient(notebook, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(NOTEBOOKS)}}).execute()
    probe = json.loads(notebook.cells[-1].outputs[0]["text"])
    runs = Path(probe["runs"])
    assert runs.is_relative_to(tmp_path), f"the small budget wrote to {runs}"
    return notebook.cells[:-1], probe


def images(cells):
    return sum("image/png" in output.get("data", {}) for cell in cells if cell.cell_type == "code"
               for output in cell.outputs)


def test_the_notebooks_are_the_numbered_seven():
    assert sorted(path.stem for path in NOTEBOOKS.glob("*.ipynb")) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_every_committed_notebook_shows_its_plots(name):
    """What a reader sees on GitHub without running anything."""
    assert images(nbformat.read(NOTEBOOKS / f"{name}.ipynb", as_version=4).cells) >= 1


def test_quickstart_improves_the_users_network(monkeypatch, tmp_path):
    cells, probe = execute("00_quickstart", monkeypatch, tmp_path)
    assert probe["last"] > probe["first"]
    assert images(cells) >= 1


def test_system_identification_compares_the_three_algorithms(monkeypatch, tmp_path):
    cells, probe = execute("01_system_identification", monkeypatch, tmp_path)
    assert probe["rows"] == ["true", "nearest representable", "SGA", "ASAGA", "MGA"]
    assert probe["generations"] == {name: [6] for name in ("SGA", "ASAGA", "MGA")}
    assert images(cells) >= 3


def test_cart_pole_runs_both_algorithms_on_both_tasks(monkeypatch, tmp_path):
    cells, probe = execute("02_cart_pole", monkeypatch, tmp_path)
    assert probe["rows"] == 4 and probe["seeds"] == [2, 2, 2, 2]
    assert probe["states"] == [4, 4, 6, 6]  # seed 0's controllers of both tasks, simulated
    assert images(cells) >= 4


def test_arm_notebook_tabulates_every_case_and_bp_gets_no_gradient_from_a_black_box(monkeypatch, tmp_path):
    cells, probe = execute("03_robot_arm_mga_vs_bp", monkeypatch, tmp_path)
    rows = {(arm, case, method): updates for arm, case, method, updates in probe["rows"]}
    assert len(rows) == 10
    assert rows["2-link", "black box", "BP"] == 0  # no gradient, no update
    assert rows["2-link", "differentiable", "BP"] == 2  # an update every step
    assert images(cells) >= 3


def test_the_ablation_switches_each_rule_off(monkeypatch, tmp_path):
    cells, probe = execute("04_what_mga_changes", monkeypatch, tmp_path)
    capped, pm = probe["capped"], probe["pm"]
    assert capped["both (the recipe)"] > 0 and capped["capping only"] > 0
    assert capped["adaptive pm only"] == 0 and capped["neither"] == 0
    assert pm["capping only"] == pm["neither"] == [0.01]
    assert len(pm["both (the recipe)"]) > 1 and len(pm["adaptive pm only"]) > 1
    assert probe["conditions"] == 4  # the recipe and 3 ablations: the small budget's sweeps reuse them
    assert images(cells) >= 4


def test_gymnasium_notebook_evolves_by_hand_and_from_the_recipe_and_replays(monkeypatch, tmp_path):
    cells, probe = execute("05_gymnasium", monkeypatch, tmp_path)
    assert probe["by_hand"] == 3 and probe["seeds"] == [0, 1]
    assert probe["replayed"] == probe["reported"]
    assert images(cells) >= 3


def test_memory_notebook_reads_the_memory_and_maps_the_625_states(monkeypatch, tmp_path):
    """At the small budget the champion is barely trained, so only the structure is asserted:
    a 1,000-action trajectory with the 2 units' memory and 3 observed inputs, held-out estimates
    of the 3 velocities for the second half from both readouts, and the map of the 625 states
    (that its count is the generalization score: tests/test_analysis.py)."""
    cells, probe = execute("06_memory", monkeypatch, tmp_path)
    assert probe["seeds"] == [0]
    assert probe["shapes"] == [[1001, 6], [1001, 3], [1001, 3], [501, 3], [501, 3]]  # 3 units of memory
    assert probe["r2"] == [3, 3] and probe["grid"] == [25, 25]
    assert images(cells) >= 2
