"""Window-preparation benchmark: the training cache's per-log job, one target per call against
the targets of a window together (:func:`graphsim.train.data.sampling.prepare_log`), printed as JSON.

``python -m graphsim.tools.bench.window_prep --data DIR [--logs K] [--preprocess FILE] [--model M]
[--rounds R]`` reads the first K logs, samples every labelled pedestrian's windows under the
protocol and prepares each log's windows both ways, back to back per log and alternating which
goes first, R rounds; it reports windows per second of each, the speed-up, whether every array
agreed bit for bit and the windows per distinct frame set, with the CPU and the load average
before and after. Times are process CPU seconds (run it with one thread, ``OMP_NUM_THREADS=1``);
reading the logs is not timed (it is the same either way).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from graphsim.runtime.common.configio import load_config, to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig
from graphsim.runtime.preprocessing.inputs import INPUT_NAMES, GraphInputs
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.tools.bench.machine import machine_info
from graphsim.train.data.config import DataConfig
from graphsim.train.data.logs import discover_logs, load_log
from graphsim.train.data.sampling import LogWindows, log_jobs, prepare_log, sample_windows_of_logs


def one_target_per_call(job: LogWindows) -> list[GraphInputs]:
    """The per-log job as it was: one ``prepare`` call per window and target."""
    pre = Preprocessor(job.lane_map, job.config)
    return [pre.prepare(w, targets=[t]) for w, t in zip(job.windows, job.track_ids, strict=True)]


def _same(a: Sequence[GraphInputs], b: Sequence[GraphInputs]) -> bool:
    return len(a) == len(b) and all(
        getattr(x, f).shape == getattr(y, f).shape and getattr(x, f).tobytes() == getattr(y, f).tobytes()
        for x, y in zip(a, b, strict=True)
        for f in INPUT_NAMES
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Run the benchmark; exit code 2 on bad input, 1 when the two ways disagree."""
    parser = argparse.ArgumentParser(prog="python -m graphsim.tools.bench.window_prep", description=__doc__)
    parser.add_argument("--data", type=Path, required=True, help="folder of labelled .mcap logs")
    parser.add_argument("--logs", type=int, default=8, help="the first K logs (sorted paths)")
    parser.add_argument("--preprocess", type=Path, default=None, help="PreprocessConfig .json/.yaml file")
    parser.add_argument("--model", default="graphsim", choices=["graphsim", "social_stgcnn"])
    parser.add_argument("--rounds", type=int, default=2, help="times each log is prepared each way")
    args = parser.parse_args(argv)

    from graphsim.train.fit.runs import ModelChoice, preprocess_for

    try:
        if args.logs < 1 or args.rounds < 1:
            raise GraphsimInputError("--logs and --rounds must be >= 1")
        base = load_config(PreprocessConfig, args.preprocess) if args.preprocess else PreprocessConfig()
        config = preprocess_for(ModelChoice(args.model), base)
        data_dir = Path(args.data)
        logs = [load_log(p, data_dir) for p in discover_logs(data_dir)[: args.logs]]
        pending, _ = sample_windows_of_logs(logs, None, DataConfig(use_manifest=False), config)
        _, jobs = log_jobs(logs, pending, list(range(len(pending.windows))), config)
    except GraphsimInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    ways = {"one_target": one_target_per_call, "batched": prepare_log}
    seconds = dict.fromkeys(ways, 0.0)
    agree = True
    load_before = os.getloadavg()
    for r in range(args.rounds):
        for li, job in enumerate(jobs):
            order = list(ways) if (r + li) % 2 == 0 else list(ways)[::-1]
            outputs = {}
            for name in order:
                start = time.process_time()  # CPU time: the machine may be shared
                outputs[name] = ways[name](job)
                seconds[name] += time.process_time() - start
            agree &= _same(outputs["one_target"], outputs["batched"])
    windows = len(pending.windows) * args.rounds
    frame_sets = sum(len(set(job.end_indices)) for job in jobs)
    report = {
        "benchmark": "window_prep",
        "data": str(data_dir),
        "logs": len(logs),
        "windows": len(pending.windows),
        "windows_per_frame_set": len(pending.windows) / max(frame_sets, 1),
        "rounds": args.rounds,
        "model": args.model,
        "preprocess": to_dict(config),
        "cpu_s": seconds,
        "windows_per_cpu_s": {k: windows / v for k, v in seconds.items()},
        "speed_up": seconds["one_target"] / seconds["batched"],
        "bit_identical": agree,
        "load_average_before": load_before,
        "load_average_after": os.getloadavg(),
        "machine": machine_info(),
    }
    print(json.dumps(report, indent=1))
    return 0 if agree else 1


if __name__ == "__main__":
    sys.exit(main())
