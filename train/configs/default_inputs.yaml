# Preprocessing of the shipped default (a PreprocessConfig; every other field its default): node features
# and dynamics in the ego's heading frame (invariant to rigid motions of the world), dynamics relative to
# the target, and the target's map context (kerb and crosswalk distances, on-road flag, and where it stands
# relative to the ego's lane corridor; beyond the paper).
# Use: graphsim train --data DIR --out RUN --config tuned --preprocess train/configs/default_inputs.yaml \
#          --model-config train/configs/narrow.yaml
feature_frame: ego_heading
dynamics_frame: target_relative
target_map_context: kerb_crosswalk_ego_path
