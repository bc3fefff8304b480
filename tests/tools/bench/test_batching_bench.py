from graphsim.tools.bench.batching_bench import bench_batching


def test_the_batched_call_gives_the_per_frame_probabilities_and_both_are_timed(graphsim_model_path):
    result = bench_batching(str(graphsim_model_path), vehicles=3, pedestrians=2, objects=6, repeats=2)
    assert result["targets"] == [2, 2, 2] and result["repeats"] == 2
    timed = result["round_cpu_ms_median"]
    assert timed["per_frame_calls"] > 0 and timed["one_batched_call"] > 0
    assert result["batched_over_per_frame"] == timed["one_batched_call"] / timed["per_frame_calls"]
    # fp32: a target's output does not depend on the other frames in the call, up to GEMM rounding
    assert result["max_abs_dp_batched_vs_per_frame"] < 1e-5
