//! Physics simulator backend: scenes, gripper, renderer, ground truth
