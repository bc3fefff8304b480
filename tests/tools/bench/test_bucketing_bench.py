import numpy as np

from graphsim.tools.bench.bucketing_bench import bench_bucketing, best_groups


def test_best_groups_minimise_padded_rows():
    counts = np.array([48, 5, 40, 6, 48, 7])
    groups = best_groups(counts, 2)
    assert [sorted(g.tolist()) for g in groups] == [[1, 3, 5], [0, 2, 4]]  # 3 x 7 + 3 x 48 rows
    assert sorted(np.concatenate(best_groups(counts, 3)).tolist()) == list(range(6))  # every target once
    assert len(best_groups(counts[:2], 3)) == 2


def test_split_calls_give_the_single_call_probabilities(graphsim_model_path):
    result = bench_bucketing(str(graphsim_model_path), 6, 30, frames=4, repeats=1)
    one, two = result["calls"]["1"], result["calls"]["2"]
    assert result["frames"] == 4 and result["machine"]["isa_flags"] is not None
    assert two["padded_node_rows_mean"] <= one["padded_node_rows_mean"]
    assert one["real_node_rows_mean"] <= two["padded_node_rows_mean"]
    # fp32: a target's output does not depend on the others in the call or on its padding, up to the
    # rounding of a different GEMM blocking (≈ 1e-7 on a probability; 1e-5 as the export check's bound)
    assert one["max_abs_dp_vs_one_call"] == 0 and two["max_abs_dp_vs_one_call"] < 1e-5
