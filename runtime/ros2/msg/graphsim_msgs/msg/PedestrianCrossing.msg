# One pedestrian's crossing prediction.
# The tracked object's id (TrackedObject.object_id).
unique_identifier_msgs/UUID object_id
# Probability in [0, 1] that the pedestrian crosses in front of the ego vehicle.
float32 probability
# probability >= the model's decision threshold.
bool crossing
