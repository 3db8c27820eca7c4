//! SMPL's 24-joint skeleton: names, kinematic tree and left/right pairs, in one place.

pub const NUM_JOINTS: usize = 24;
/// Joints driven by `body_pose` (all but the pelvis), 23 x 3 = 69 axis-angle floats.
pub const NUM_BODY_JOINTS: usize = NUM_JOINTS - 1;

/// SMPL joint names in SMPL's order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "pelvis",
    "left_hip",
    "right_hip",
    "spine1",
    "left_knee",
    "right_knee",
    "spine2",
    "left_ankle",
    "right_ankle",
    "spine3",
    "left_foot",
    "right_foot",
    "neck",
    "left_collar",
    "right_collar",
    "head",
    "left_shoulder",
    "right_shoulder",
    "left_elbow",
    "right_elbow",
    "left_wrist",
    "right_wrist",
    "left_hand",
    "right_hand",
];

/// Parent of each joint; the pelvis (root) has none. Every parent precedes its child, so
/// one pass in index order visits parents first.
pub const PARENTS: [Option<usize>; NUM_JOINTS] = [
    None,
    Some(0),
    Some(0),
    Some(0),
    Some(1),
    Some(2),
    Some(3),
    Some(4),
    Some(5),
    Some(6),
    Some(7),
    Some(8),
    Some(9),
    Some(9),
    Some(9),
    Some(12),
    Some(13),
    Some(14),
    Some(16),
    Some(17),
    Some(18),
    Some(19),
    Some(20),
    Some(21),
];

/// Index of each joint's mirror image (left <-> right; centre joints map to themselves).
pub const MIRROR_JOINT: [usize; NUM_JOINTS] = [
    0, 2, 1, 3, 5, 4, 6, 8, 7, 9, 11, 10, 12, 14, 13, 15, 17, 16, 19, 18, 21, 20, 23, 22,
];

pub const PELVIS: usize = 0;
pub const LEFT_HIP: usize = 1;
pub const RIGHT_HIP: usize = 2;
pub const NECK: usize = 12;
pub const HEAD: usize = 15;

/// The joint index of a name, for users who address joints by name.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|n| *n == name)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tree_is_topologically_ordered() {
        for (j, p) in PARENTS.iter().enumerate() {
            match p {
                None => assert_eq!(j, 0),
                Some(p) => assert!(*p < j),
            }
        }
    }

    #[test]
    fn mirror_is_an_involution_that_swaps_sides() {
        for j in 0..NUM_JOINTS {
            let m = MIRROR_JOINT[j];
            assert_eq!(MIRROR_JOINT[m], j);
            let name = JOINT_NAMES[j];
            let expected = if let Some(rest) = name.strip_prefix("left_") {
                format!("right_{rest}")
            } else if let Some(rest) = name.strip_prefix("right_") {
                format!("left_{rest}")
            } else {
                name.to_string()
            };
            assert_eq!(JOINT_NAMES[m], expected);
            // The mirror of a parent is the parent of the mirror.
            assert_eq!(PARENTS[m], PARENTS[j].map(|p| MIRROR_JOINT[p]));
        }
    }
}
