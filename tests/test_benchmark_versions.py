"""The before/after table of `neuroevo.benchmarks.versions` from bench results."""
from neuroevo.benchmarks.versions import table_rows


def bench_result(single, generation_s, arm_s):
    return {"rows": [{"plant": "SinglePole", "dtype": "float32", "population": 10000, "method": "compiled",
                      "steps_per_s": single * 1e6},
                     {"plant": "SinglePole", "dtype": "float32", "population": 10000, "method": "eager",
                      "steps_per_s": 1e6}],
            "generation": {"compiled_s": generation_s}, "arms": [{"recipe": "arm1_mga.toml", "compiled_s": arm_s}]}


def test_each_figure_is_its_commits_best_and_the_ratio_says_faster_after_above_one():
    before = [bench_result(40.0, 0.020, 0.010), bench_result(50.0, 0.025, 0.008)]
    after = [bench_result(45.0, 0.010, 0.016), bench_result(30.0, 0.012, 0.020)]
    assert table_rows(before, after) == [
        ["SinglePole float32 P = 10,000, M steps/s", "50.00", "45.00", "0.90"],  # rates: the highest
        ["double pole generation, ms", "20.00", "10.00", "2.00"],  # times: the lowest, before / after
        ["arm1_mga.toml fitness, ms", "8.00", "16.00", "0.50"]]
