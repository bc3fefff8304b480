import math
import shutil

from graphsim.tools.bench.session_bench import OPTION_VARIANTS, bench_sessions


def test_variants_run_the_same_inputs_and_name_their_distance_to_the_shipped_options(graphsim_model_path, tmp_path):
    copy = shutil.copy(graphsim_model_path, tmp_path / "copy.onnx")
    result = bench_sessions(str(graphsim_model_path), compare=[str(copy)], targets=3, objects=10, frames=3)
    variants = result["variants"]
    assert list(variants) == ["shipped", "shipped again", *OPTION_VARIANTS, "copy.onnx"]
    assert result["frames"] == 3 and variants["shipped"]["vs_first"] == 1.0
    # the same options and model compute the same kernels: bit-identical probabilities
    assert variants["shipped again"]["max_abs_dp_vs_first"] == 0.0
    assert variants["copy.onnx"]["max_abs_dp_vs_first"] == 0.0
    # other graph optimisations reorder float sums only (1e-5 as the export check's bound)
    assert all(v["max_abs_dp_vs_first"] < 1e-5 and v["cpu_ms_median"] > 0 for v in variants.values())


def test_profile_sums_kernel_time_by_op_type(graphsim_model_path):
    result = bench_sessions(str(graphsim_model_path), targets=3, objects=10, frames=2, profile=True)
    (profile,) = result["profile"].values()
    ops = profile["by_op_type"]
    assert profile["runs"] == 2 and {"LSTM", "MatMul"} <= set(ops)
    assert math.isclose(sum(v["share"] for v in ops.values()), 1.0)
    assert math.isclose(sum(v["us_per_run"] for v in ops.values()), profile["kernel_us_per_run"])
