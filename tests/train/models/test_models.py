from pathlib import Path

import pytest
import torch
import yaml

from graphsim.runtime.common.configio import from_dict, to_dict
from graphsim.runtime.common.errors import GraphsimInputError
from graphsim.runtime.preprocessing.config import PreprocessConfig, TargetMapContext
from graphsim.runtime.preprocessing.preprocessor import SECTION_COLUMNS, FeatureSection
from graphsim.train.models.baselines import SF_GRU_MISSING_MODALITIES, baseline_preprocess
from graphsim.train.models.config import (
    LEGACY_INPUT_KEYS,
    MODEL_PRESETS,
    AttentionKind,
    DynamicsFeatures,
    GraphNorm,
    ModelConfig,
    ModelKind,
    stored_model_config,
)
from graphsim.train.models.registry import build_model as _build_model
from graphsim.train.models.registry import fit_input_normalization, inference_copy
from graphsim.train.nn.attention import LastState, TemporalAttention
from graphsim.train.nn.normalization import MaskedBatchNorm

torch.set_num_threads(1)

SMALL = {"gcn_hidden_channels": 8, "embedding_dim": 16, "lstm_hidden_size": 8, "attention_dim": 8, "gru_hidden_size": 8}
D = DynamicsFeatures
VARIANTS = {
    "complete": ModelConfig(**SMALL),
    "graph_ped": ModelConfig(ego_dynamics=D.NONE, **SMALL),
    "graph_veh": ModelConfig(ped_dynamics=D.NONE, **SMALL),
    "ped_loc": ModelConfig(ped_dynamics=D.LOCATION, ego_dynamics=D.NONE, **SMALL),
    "ped_vel": ModelConfig(ped_dynamics=D.VELOCITY, ego_dynamics=D.NONE, **SMALL),
    "veh_loc": ModelConfig(ego_dynamics=D.LOCATION, **SMALL),
    "veh_vel": ModelConfig(ego_dynamics=D.VELOCITY, **SMALL),
    "last_state": ModelConfig(attention=AttentionKind.LAST_STATE, **SMALL),
    "layer_norm": ModelConfig(graph_norm=GraphNorm.LAYER, **SMALL),
    "social_stgcnn": ModelConfig(kind=ModelKind.SOCIAL_STGCNN, **SMALL),
    "sf_gru": ModelConfig(kind=ModelKind.SF_GRU, **SMALL),
    "vehicle_bicycle_off": ModelConfig(feature_sections_off=(FeatureSection.VEHICLE, FeatureSection.BICYCLE), **SMALL),
}


def _preprocess(config):
    """The preprocessing each kind trains on (its input width follows from it)."""
    pre = PreprocessConfig()
    return baseline_preprocess(pre) if config.kind is ModelKind.SOCIAL_STGCNN else pre


def build_model(config):
    return _build_model(config, _preprocess(config))


def _inputs(config, p=4, n=6, seed=0):
    gen = torch.Generator().manual_seed(seed)
    pre = _preprocess(config)
    t = pre.window_frames
    adj = torch.rand(p, t, n, n, generator=gen)
    return {
        "nodes": torch.rand(p, t, n, pre.num_node_features, generator=gen),
        "adjacency": (adj + adj.transpose(-1, -2)) / 2,
        "node_mask": torch.ones(p, n),
        "ped_dynamics": torch.randn(p, t, 4, generator=gen) * 300 + 1000,
        "ego_dynamics": torch.randn(p, t, 4, generator=gen) * 300 + 1000,
    }


def _pad_inputs(batch, extra):
    p, t, n, q = batch["nodes"].shape
    nodes = torch.cat([batch["nodes"], torch.zeros(p, t, extra, q)], dim=2)
    adj = torch.zeros(p, t, n + extra, n + extra)
    adj[:, :, :n, :n] = batch["adjacency"]
    idx = torch.arange(n, n + extra)
    adj[:, :, idx, idx] = 1.0
    mask = torch.cat([batch["node_mask"], torch.zeros(p, extra)], dim=1)
    return {**batch, "nodes": nodes, "adjacency": adj, "node_mask": mask}


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_every_variant_gives_one_probability_per_target(name):
    torch.manual_seed(0)
    config = VARIANTS[name]
    model = build_model(config).eval()
    batch = _inputs(config)
    prob = model(**batch)
    assert prob.shape == (4,)
    assert torch.all((prob > 0) & (prob < 1))
    assert torch.allclose(torch.sigmoid(model.logits(**batch)), prob)


@pytest.mark.parametrize("name", ["complete", "social_stgcnn", "layer_norm", "sf_gru"])
@pytest.mark.parametrize("training", [False, True])
def test_appending_padded_nodes_changes_nothing(name, training):
    torch.manual_seed(1)
    config = VARIANTS[name]
    model = build_model(config)
    twin = build_model(config)
    twin.load_state_dict(model.state_dict())
    model.train(training)
    twin.train(training)
    batch = _inputs(config)
    batch["node_mask"][2, 4:] = 0.0  # a target that already has padding
    batch["nodes"][2, :, 4:] = 0.0
    with torch.no_grad():
        out = model(**batch)
        out_padded = twin(**_pad_inputs(batch, extra=5))
    assert torch.allclose(out, out_padded, atol=1e-6)
    for key, value in model.state_dict().items():
        assert torch.allclose(value.float(), twin.state_dict()[key].float(), atol=1e-6), key


def test_dropped_dynamics_streams_have_no_lstm_and_ignore_the_input():
    model = build_model(VARIANTS["graph_ped"]).eval()
    assert model.ego_lstm is None and model.ped_lstm is not None
    batch = _inputs(VARIANTS["graph_ped"])
    with torch.no_grad():
        a = model(**batch)
        b = model(**{**batch, "ego_dynamics": torch.zeros_like(batch["ego_dynamics"])})
    assert torch.equal(a, b)
    # a location-only stream ignores velocities
    loc = build_model(VARIANTS["ped_loc"]).eval()
    changed = batch["ped_dynamics"].clone()
    changed[..., 2:] = 0.0
    with torch.no_grad():
        assert torch.equal(loc(**batch), loc(**{**batch, "ped_dynamics": changed}))


def test_sf_gru_ignores_the_graph_and_names_missing_modalities():
    model = build_model(VARIANTS["sf_gru"]).eval()
    batch = _inputs(VARIANTS["sf_gru"])
    other = {**batch, "nodes": torch.rand_like(batch["nodes"]), "adjacency": torch.eye(6).expand(4, 5, 6, 6)}
    with torch.no_grad():
        assert torch.equal(model(**batch), model(**other))
    assert SF_GRU_MISSING_MODALITIES == ("local_box", "local_context", "pose")


def test_fit_input_normalization_standardises_dynamics():
    config = VARIANTS["complete"]
    model = build_model(config)
    batches = [_inputs(config, seed=s) for s in range(3)]
    batches[0]["ego_dynamics"][..., 3] = 7.0
    for b in batches[1:]:
        b["ego_dynamics"][..., 3] = 7.0  # a constant feature keeps scale 1
    fit_input_normalization(model, batches)
    ped = torch.cat([model.ped_normalizer(b["ped_dynamics"]).reshape(-1, 4) for b in batches])
    assert torch.allclose(ped.mean(0), torch.zeros(4), atol=1e-4)
    assert torch.allclose(ped.std(0, unbiased=False), torch.ones(4), atol=1e-4)
    assert model.ego_normalizer.std[3] == 1.0 and model.ego_normalizer.mean[3] == pytest.approx(7.0)
    assert {"ped_normalizer.mean", "ego_normalizer.std"} <= set(model.state_dict())
    with pytest.raises(ValueError):
        fit_input_normalization(model, [])


def test_attention_forms():
    torch.manual_seed(2)
    att = TemporalAttention(6, 4)
    constant = torch.randn(3, 1, 6).expand(3, 5, 6)
    out = att(constant)
    assert out.shape == (3, 12)
    # attending over identical steps returns that step as context
    assert torch.allclose(out[:, :6], constant[:, 0], atol=1e-6)
    assert torch.allclose(out[:, 6:], constant[:, -1])
    seq = torch.randn(3, 5, 6)
    assert torch.equal(LastState(6)(seq), seq[:, -1])


def test_same_seed_same_model():
    torch.manual_seed(5)
    a = build_model(VARIANTS["complete"])
    torch.manual_seed(5)
    b = build_model(VARIANTS["complete"])
    batch = _inputs(VARIANTS["complete"])
    assert torch.equal(a.eval()(**batch), b.eval()(**batch))


def test_model_config_roundtrip_and_validation():
    config = VARIANTS["graph_veh"]
    assert from_dict(ModelConfig, to_dict(config)) == config
    with pytest.raises(GraphsimInputError, match="social_stgcnn"):
        _build_model(ModelConfig(kind=ModelKind.SOCIAL_STGCNN), PreprocessConfig())
    with pytest.raises(GraphsimInputError, match="temporal_kernel"):
        ModelConfig(temporal_kernel=2)
    with pytest.raises(GraphsimInputError, match="sf_gru"):
        ModelConfig(kind=ModelKind.SF_GRU, ego_dynamics=D.NONE)
    with pytest.raises(GraphsimInputError, match="unknown config key"):
        from_dict(ModelConfig, {"lstm_size": 3})
    with pytest.raises(GraphsimInputError, match=r"^model config 'attention_dim' must be >= 1, got 0$"):
        ModelConfig(attention_dim=0)


def test_input_width_follows_from_the_preprocessing():
    pre = baseline_preprocess(PreprocessConfig())
    assert pre.num_node_features == 2
    assert pre.clustering.value == "none" and pre.edge_weights.value == "inverse_distance"
    assert pre.adjacency_norm.value == "laplacian"
    model = _build_model(ModelConfig(kind=ModelKind.SOCIAL_STGCNN, lstm_hidden_size=32), pre)
    assert model.gcn1.spatial.in_channels == 2 and model.graph_lstm.hidden_size == 32
    model = _build_model(ModelConfig(), PreprocessConfig())
    assert model.graph_lstm.input_size == 512  # the paper's target embedding width
    assert model.gcn1.spatial.in_channels == 35
    with_map = PreprocessConfig(target_map_context=TargetMapContext.KERB_CROSSWALK)
    assert _build_model(ModelConfig(), with_map).gcn1.spatial.in_channels == 38
    assert not {"num_node_features", "window_frames"} & set(to_dict(ModelConfig()))


def test_stored_configs_with_legacy_input_sizes_are_checked_then_dropped():
    stored = to_dict(ModelConfig(lstm_hidden_size=8)) | {"num_node_features": 35, "window_frames": 5}
    assert set(LEGACY_INPUT_KEYS) <= set(stored)
    assert stored_model_config(stored, PreprocessConfig()) == ModelConfig(lstm_hidden_size=8)
    with pytest.raises(GraphsimInputError, match=r"model_config\.num_node_features=35 .* num_node_features=2"):
        stored_model_config(stored, baseline_preprocess(PreprocessConfig()))
    with pytest.raises(GraphsimInputError, match=r"window_frames=5 .* window_frames=8"):
        stored_model_config(stored, PreprocessConfig(window_frames=8))
    with pytest.raises(GraphsimInputError, match="unknown config key"):
        stored_model_config({"lstm_size": 3}, PreprocessConfig())


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_folded_norms_give_the_same_probabilities(name):
    config = VARIANTS[name]
    torch.manual_seed(5)
    model = build_model(config)
    inputs = _inputs(config)
    model.train()
    with torch.no_grad():
        model(**inputs)  # non-trivial running statistics
    model.eval()
    folded = inference_copy(model)
    assert not any(isinstance(m, MaskedBatchNorm) for m in folded.modules())
    with torch.no_grad():
        assert torch.allclose(folded(**inputs), model(**inputs), atol=1e-6)
    assert any(isinstance(m, MaskedBatchNorm) for m in model.modules()) == (
        config.kind is not ModelKind.SF_GRU and config.graph_norm is GraphNorm.MASKED_BATCH
    )


def test_model_presets_paper_is_the_default_and_compact_and_narrow_are_smaller():
    assert MODEL_PRESETS["paper"] == ModelConfig()
    compact = MODEL_PRESETS["compact"]
    assert compact.embedding_dim < ModelConfig().embedding_dim
    sizes = {k: sum(p.numel() for p in build_model(c).parameters()) for k, c in MODEL_PRESETS.items()}
    assert sizes["compact"] * 5 < sizes["paper"] and sizes["narrow"] * 3 < sizes["compact"]
    # train/configs/<name>.yaml is the same architecture (as `graphsim train --model-config` reads it)
    for name in ("compact", "narrow"):
        path = Path(__file__).parents[3] / "train" / "configs" / f"{name}.yaml"
        assert from_dict(ModelConfig, yaml.safe_load(path.read_text())) == MODEL_PRESETS[name]


def test_the_five_sections_tile_the_35_columns_in_layout_order():
    columns = [c for section in FeatureSection for c in section.columns]
    assert columns == list(range(SECTION_COLUMNS))
    assert FeatureSection.EGO.columns == range(7, 14) and FeatureSection.BICYCLE.index == 4


@pytest.mark.parametrize("off", [(s,) for s in FeatureSection] + [(FeatureSection.TARGET, FeatureSection.EGO)])
def test_sections_switched_off_cannot_influence_the_output(off):
    config = ModelConfig(feature_sections_off=off, **SMALL)
    torch.manual_seed(2)
    model = build_model(config)
    model.train()
    batch = _inputs(config)
    with torch.no_grad():
        model(**batch)  # non-trivial running statistics
    model.eval()
    dropped = [c for s in off for c in s.columns]
    assert model.gcn1.spatial.in_channels == 35 - len(dropped)
    noisy = batch["nodes"].clone()
    noisy[..., dropped] = torch.randn(*noisy.shape[:-1], len(dropped)) * 1e6
    kept_changed = batch["nodes"].clone()
    kept = next(c for c in range(35) if c not in dropped)
    kept_changed[..., kept] += 1.0
    folded = inference_copy(model)
    for m in (model, folded):
        with torch.no_grad():
            reference = m(**batch)
            assert torch.equal(m(**{**batch, "nodes": noisy}), reference)
            assert (m(**{**batch, "nodes": kept_changed}) - reference).abs().max() > 1e-5


def test_feature_sections_off_config_is_checked():
    assert ModelConfig().feature_sections_off == ()  # the paper: all five sections
    loaded = from_dict(ModelConfig, {"feature_sections_off": ["ego", "vehicle"]})
    assert loaded.feature_sections_off == (FeatureSection.EGO, FeatureSection.VEHICLE)
    assert from_dict(ModelConfig, to_dict(loaded)) == loaded
    with pytest.raises(GraphsimInputError, match=r"feature_sections_off\[1\]': 'cyclist' is not one of"):
        from_dict(ModelConfig, {"feature_sections_off": ["ego", "cyclist"]})
    with pytest.raises(GraphsimInputError, match="names a section twice"):
        ModelConfig(feature_sections_off=(FeatureSection.EGO, FeatureSection.EGO))
    with pytest.raises(GraphsimInputError, match="sf_gru reads no node features"):
        ModelConfig(kind=ModelKind.SF_GRU, feature_sections_off=(FeatureSection.EGO,))
    with pytest.raises(GraphsimInputError, match="every node feature"):
        _build_model(ModelConfig(feature_sections_off=tuple(FeatureSection)), PreprocessConfig())
    with pytest.raises(GraphsimInputError, match="needs the Graph-SIM node layout"):
        off = (FeatureSection.EGO,)
        _build_model(
            ModelConfig(kind=ModelKind.SOCIAL_STGCNN, feature_sections_off=off), baseline_preprocess(PreprocessConfig())
        )
    # every section off still leaves the map context's columns
    with_map = PreprocessConfig(target_map_context=TargetMapContext.KERB_CROSSWALK)
    assert _build_model(ModelConfig(feature_sections_off=tuple(FeatureSection)), with_map).gcn1.spatial.in_channels == 3


def test_the_default_model_reads_every_column_and_keeps_its_state_dict():
    torch.manual_seed(4)
    default = build_model(VARIANTS["complete"])
    torch.manual_seed(4)
    off = build_model(VARIANTS["vehicle_bicycle_off"])
    assert default.node_columns is None and default.gcn1.spatial.in_channels == 35
    batch = _inputs(VARIANTS["complete"])
    assert default.node_input(batch["nodes"]) is batch["nodes"]
    # the column selection is derived from the config, not a weight: same keys, only gcn1's input width differs
    assert set(off.state_dict()) == set(default.state_dict())
    differ = {k for k, v in off.state_dict().items() if v.shape != default.state_dict()[k].shape}
    assert differ and all(k.startswith("gcn1.") for k in differ)
