"""Build the window cache of `scale_statistic: p99` from the `max` cache of the same preprocessing and
split: only the fitted speed / length / width scales differ. The raw values are recovered from the
`max` nodes (value x scale_max), the 99th percentiles of the non-zero training values taken as
prepare_dataset takes them, and the columns rescaled; float32 results agree with a direct
preparation to within a couple of ulps (the round trip is checked on the `max` columns below)."""

import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from graphsim.runtime.preprocessing.config import DynamicsFrame, FeatureFrame, PreprocessConfig
from graphsim.runtime.preprocessing.preprocessor import COLUMN_LENGTH, COLUMN_SPEED, COLUMN_WIDTH, FEATURES_PER_SECTION
from graphsim.train.data.config import DataConfig, ScaleStatistic, Split
from graphsim.train.data.logs import discover_logs
from graphsim.train.data.sampling import fit_scales
from graphsim.train.data.windows import PreparedData, _load_cache, _save_cache, cache_key, cache_path, data_hash

# usage: python THIS.py DATA_DIR CACHE_DIR FOLD (the cache folder the fits use: `graphsim train --cache-dir`)
data_dir, cache_dir, fold = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3]
t0 = time.time()
pre = PreprocessConfig(dynamics_frame=DynamicsFrame.TARGET_RELATIVE, feature_frame=FeatureFrame.EGO_HEADING)
paths = discover_logs(data_dir)
dc_max = DataConfig(test_family=fold)
dc_p99 = dataclasses.replace(dc_max, scale_statistic=ScaleStatistic.P99)
src = _load_cache(cache_path(cache_dir, cache_key(data_hash(data_dir, paths, dc_max), pre)))
dhash = data_hash(data_dir, paths, dc_p99)
dst = cache_path(cache_dir, cache_key(dhash, pre))
sc = src.preprocess.scales
scale_max = np.array([sc.speed_mps, sc.length_m, sc.width_m])
cols = [[FEATURES_PER_SECTION * s + c for s in range(5)] for c in (COLUMN_SPEED, COLUMN_LENGTH, COLUMN_WIDTH)]
train = src.splits[Split.TRAIN]
raw = [train.nodes[..., c].astype(np.float64) * m for c, m in zip(cols, scale_max, strict=True)]
p99 = np.array([np.quantile(r[r > 0], 0.99) for r in raw])
fitted = dataclasses.replace(src.preprocess, scales=fit_scales(p99, pre.scales))
print("max scales", scale_max, "p99 scales", p99, flush=True)
new = {}
for split, ws in src.splits.items():
    nodes = ws.nodes.copy()
    for c, m, q in zip(cols, scale_max, p99, strict=True):
        r = ws.nodes[..., c].astype(np.float64) * m
        assert np.allclose((r / m).astype(np.float32), ws.nodes[..., c], rtol=2e-7, atol=0)  # the round trip
        nodes[..., c] = (r / q).astype(np.float32)
    new[split] = dataclasses.replace(ws, nodes=nodes)
_save_cache(
    dst,
    PreparedData(
        splits=new, preprocess=fitted, data_hash=dhash, cache_key=dst.stem.removeprefix("windows-"), stats=src.stats
    ),
)
print("wrote", dst, round(time.time() - t0), "s")
