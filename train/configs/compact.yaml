# The "compact" Graph-SIM (graphsim.train.models.config.MODEL_PRESETS["compact"]): a deviation from
# the paper's 512-dim target embedding for the edge latency budget (docs/results.md "Shipped models").
# Use: graphsim train --data DIR --out RUN --config tuned --model-config train/configs/compact.yaml
gcn_hidden_channels: 32
embedding_dim: 128
lstm_hidden_size: 64
attention_dim: 64
