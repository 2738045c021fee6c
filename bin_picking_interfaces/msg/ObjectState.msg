# Ground truth of one simulated object (evaluation only: a real cell cannot know this).
string name           # e.g. "random_urdfs/017" or "duck_vhacd"
int32 id              # simulator body id, stable for the life of the scene
geometry_msgs/Pose pose   # body pose in the world frame
bool in_basket        # centre of mass inside the basket's inner volume
