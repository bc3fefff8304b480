"""Build the window cache of `ego_map.yaml` (target_map_context: kerb_crosswalk) from the cache of
`ego.yaml` on the same data and split: the map context only appends three columns to node 0 (the
other 35 columns, the adjacency, the dynamics and the fitted scales are those of the plain config,
as tests/runtime/preprocessing/test_map_context.py asserts), so they are computed for every
window's target positions and appended. Checked against the real pipeline (Preprocessor.prepare)
on sampled windows of every split before the entry is written."""

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from graphsim.runtime.lanes import LaneIndex
from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, PreprocessConfig, TargetMapContext
from graphsim.runtime.preprocessing.map_context import target_map_context
from graphsim.runtime.preprocessing.preprocessor import Preprocessor
from graphsim.train.data.config import DataConfig
from graphsim.train.data.logs import discover_logs, load_log, read_manifest_splits
from graphsim.train.data.sampling import sample_windows_of_logs
from graphsim.train.data.windows import (
    PreparedData,
    _load_cache,
    _save_cache,
    cache_key,
    cache_path,
    data_hash,
)

# usage: python THIS.py DATA_DIR CACHE_DIR FOLD (the cache folder the fits use: `graphsim train --cache-dir`)
data_dir, cache_dir, fold = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
t0 = time.time()
pre_ego = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=FeatureFrame.EGO_HEADING)
pre_map = dataclasses.replace(pre_ego, target_map_context=TargetMapContext.KERB_CROSSWALK)
dc = DataConfig(test_family=fold if fold != "scene" else "")
paths = discover_logs(data_dir)
dhash = data_hash(data_dir, paths, dc)
src = _load_cache(cache_path(cache_dir, cache_key(dhash, pre_ego)))
dst_path = cache_path(cache_dir, cache_key(dhash, pre_map))
fitted = dataclasses.replace(src.preprocess, target_map_context=TargetMapContext.KERB_CROSSWALK)
logs = [load_log(p, data_dir=data_dir) for p in paths]
pending, stats = sample_windows_of_logs(logs, read_manifest_splits(data_dir, dc.test_family), dc, pre_map)
print("read and sampled", round(time.time() - t0), "s", flush=True)
lanes = {}


def lane_index(li: int) -> LaneIndex:
    if li not in lanes:
        lanes[li] = LaneIndex.from_proto(logs[li].lane_map)
        lanes[li].prepare_map_context(fitted.d_thresh_m)
    return lanes[li]


new = {}
rng = np.random.default_rng(0)
for split, ws in src.splits.items():
    idx = [i for i, s in enumerate(pending.splits) if s is split]
    assert len(idx) == len(ws), (split, len(idx), len(ws))
    assert np.array_equal(ws.end_timestamp_ns, [pending.windows[i].timestamps_ns[-1] for i in idx])
    assert np.array_equal(ws.labels, [pending.specs[i].crossing for i in idx])
    ctx = np.zeros((len(idx), fitted.window_frames, 3), np.float32)
    by_log = {}
    for k, i in enumerate(idx):
        by_log.setdefault(pending.log_index[i], []).append(k)
    for li, ks in by_log.items():
        xy = np.stack(
            [
                pending.windows[idx[k]].xy_m[:, pending.windows[idx[k]].track_ids.index(pending.specs[idx[k]].track_id)]
                for k in ks
            ]
        )
        ctx[ks] = target_map_context(lane_index(li), xy, fitted.d_thresh_m)
    nodes = np.zeros((*ws.nodes.shape[:-1], fitted.num_node_features), np.float32)
    nodes[..., : ws.nodes.shape[-1]] = ws.nodes
    nodes[ws.node_offsets[:-1], :, ws.nodes.shape[-1] :] = ctx
    new[split] = dataclasses.replace(ws, nodes=nodes)
    # the real pipeline on sampled windows of this split
    for k in rng.choice(len(idx), size=min(25, len(idx)), replace=False):
        i = idx[k]
        g = Preprocessor(logs[pending.log_index[i]].lane_map, fitted).prepare(
            pending.windows[i], targets=[pending.specs[i].track_id]
        )
        w = new[split].window(int(k))
        assert np.array_equal(g.nodes, w.nodes), (split, k)
        assert np.array_equal(g.adjacency, w.adjacency) and np.array_equal(g.ped_dynamics, w.ped_dynamics)
    print(split.value, len(idx), "windows; on road", float(ctx[..., 2].mean()), "checked", flush=True)
data = PreparedData(
    splits=new, preprocess=fitted, data_hash=dhash, cache_key=dst_path.stem.removeprefix("windows-"), stats=src.stats
)
_save_cache(dst_path, data)
print("wrote", dst_path, round(time.time() - t0), "s")
