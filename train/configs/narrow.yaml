# The "narrow" Graph-SIM (graphsim.train.models.config.MODEL_PRESETS["narrow"]): compact's widths halved,
# the architecture of the shipped default (docs/results.md "Shipped models").
# Use: graphsim train --data DIR --out RUN --config tuned --preprocess train/configs/default_inputs.yaml \
#          --model-config train/configs/narrow.yaml
gcn_hidden_channels: 16
embedding_dim: 64
lstm_hidden_size: 32
attention_dim: 32
