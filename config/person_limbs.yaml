# config/experiment.yaml with a person's arms as capsules (cbf_safety.core.person_limbs):
# the keypoints of bags/person_* (head 0, torso 1, left/right elbow 2/3, left/right hand 4/5);
# forearms elbow-hand 0.06 m, upper arms torso-elbow 0.07 m. Every other value: the defaults.
#   cbf_safety replay bags/person_hands_over --params config/person_limbs.yaml
safety_filter:
  ros__parameters:
    limb_starts: [2, 3, 1, 1]
    limb_ends: [4, 5, 2, 3]
    limb_radii: [0.06, 0.06, 0.07, 0.07]   # [m]
