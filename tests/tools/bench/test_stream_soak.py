"""The stream soak script: a short churn scenario against a real graphsim-stream subprocess."""

import pytest

from graphsim.tools.bench.stream_soak import goals, run_scenario


@pytest.mark.slow
@pytest.mark.timeout(180)
def test_a_short_churn_scenario_answers_every_calm_frame_and_writes_nothing():
    result = run_scenario(
        "churn",
        vehicles=3,
        rate_hz=10.0,
        duration_s=1.5,
        pedestrians=2,
        objects=6,
        burst_frames=0,
        churn_hz=100.0,
        model=None,
    )
    assert result["calm_vehicles"] == 2 and result["frames_sent"] == 30
    assert result["frames_answered"] + result["frames_skipped"] == 30 and result["frames_lost"] == 0
    assert result["evicted_new_vehicles"] > 0  # the churn reached the stream
    assert 0 < result["split_ms"]["frames"] <= 2 * (15 - 5)  # the calm answers after the first window
    assert result["split_ms"]["compute"]["median"] > 0
    assert result["stream_cpu_ms_per_frame"]["parent"] > 0 and result["stream_cpu_ms_per_frame"]["children"] == 0
    assert result["files_written_under_home"] == [] and result["stream_exit_code"] == 0
    checked = goals({"churn": result})
    assert checked["churn_no_frame_lost"] and checked["churn_nothing_written_under_home"]
