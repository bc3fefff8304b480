# Pedestrian crossing predictions of graphsim for one tracks frame.
# header: stamp and frame_id of the autoware_perception_msgs/TrackedObjects message this answers.
std_msgs/Header header
# Id of the model that computed the probabilities.
string model_id
# One entry per pedestrian with a full observation window, in no particular order.
PedestrianCrossing[] pedestrians
