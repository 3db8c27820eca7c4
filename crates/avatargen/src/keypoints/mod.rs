//! 2D body keypoints on images, for measuring pose control (PCK) and labelling photos:
//!
//! - [`blazepose`]: MediaPipe BlazePose's landmark network (the full model), run in pure
//!   Rust by tract from the ONNX file committed in `assets/keypoints/`
//!   (`tools/convert_blazepose.py` makes it from the `mediapipe` wheel; nothing is
//!   downloaded at run time);
//! - [`detector`]: MediaPipe BlazePose's person detector, run the same way, and the crop
//!   around the person it finds;
//! - [`person`]: the two together, finding the person in a photo: landmarks in pixels and
//!   metres and a person mask (MediaPipe's `PoseLandmarkCpu` on one image);
//! - [`network`]: where the bundled networks are and how tract loads them;
//! - [`joint_map`]: the one map from its 33 landmarks to SMPL's joints;
//! - [`pck`]: PCKh@0.5 as ENARF-GAN measures pose control, against the conditioning
//!   body's projected joints, and the square that frames a person from those joints.

pub mod blazepose;
pub mod detector;
pub mod joint_map;
pub mod network;
pub mod pck;
pub mod person;

pub use blazepose::{Landmark, Landmarks, PoseLandmarker, SquareRegion};
pub use detector::{PersonDetection, PixelBox, PoseDetector, RotatedSquare};
pub use joint_map::{smpl_joints_from_landmarks, DetectedJoint, SMPL_FROM_BLAZEPOSE};
pub use pck::{pck, pckh_threshold_px, square_region_around, PckCounts};
pub use person::{Mask, Person, PersonFinder};
