# The shipped default's training (train/configs/default_train.yaml) with mirror images in training: a random
# half of each batch seen mirrored (left- for right-hand traffic). The recipe that meets the leave-one-family-out
# goals (docs/results.md "Training options on the ego-path recipe"); not shipped, because the grid benchmark's
# held-out families score it 0.006 lower (docs/results.md "The shipping rule").
# Use: graphsim train --data DIR --out RUN --config train/configs/default_train_mirror.yaml \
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
augmentation: mirror
