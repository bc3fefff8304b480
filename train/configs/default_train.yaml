# Training of the shipped default (a TrainConfig): `tuned` (Adam lr 1e-3, batch 32, 3 epochs, Platt calibration
# and the val_min_precision_recall threshold) with an exponential moving average of the weights, which the
# calibration, the threshold and the checkpoint then use (train/fit/averaging.py).
# Use: graphsim train --data DIR --out RUN --config train/configs/default_train.yaml \
#          --preprocess train/configs/default_inputs.yaml --model-config train/configs/narrow.yaml
learning_rate: 1.0e-3
batch_size: 32
epochs: 3
weight_decay: 1.0e-5
grad_clip_norm: 1.0
threshold_rule: val_min_precision_recall
calibration: logistic
weight_averaging: ema
ema_decay: 0.999
