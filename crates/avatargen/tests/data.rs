use avatargen_body::{BodyModel, BodyParams, BodyPose};
use avatargen_body::model::tensor_to_points;
use tch::{Device, Kind};

#[test]
fn scratch_conventions() {
    let model = BodyModel::load_named("default").unwrap();
    let mut poses = vec![BodyPose::default()];
    for (j, aa) in [(16usize, [0.0f32, 0.0, -1.2]), (18, [0.0, -1.0, 0.0]), (18, [0.0, 1.0, 0.0]), (4, [1.0, 0.0, 0.0]), (3, [0.5,0.0,0.0])] {
        let mut p = BodyPose::default();
        if j == 18 { p.set_joint(16, [0.0, 0.0, -1.2]); }
        p.set_joint(j, aa);
        poses.push(p);
    }
    let params = BodyParams::from_poses(&poses, model.num_betas(), Device::Cpu, Kind::Float);
    let out = model.forward(&params);
    for b in 0..poses.len() {
        let j = tensor_to_points(&out.joints.get(b as i64));
        println!("pose {b}: l_shoulder {:?} l_elbow {:?} l_wrist {:?} l_knee {:?} l_ankle {:?} head {:?} neck {:?} pelvis {:?} l_hip {:?} spine3 {:?} l_hand {:?} l_foot {:?}", j[16], j[18], j[20], j[4], j[7], j[15], j[12], j[0], j[1], j[9], j[22], j[10]);
    }
    let v = tensor_to_points(&out.vertices.get(0));
    let (mut lo, mut hi) = ([9f32;3],[-9f32;3]);
    for p in &v { for k in 0..3 { lo[k]=lo[k].min(p[k]); hi[k]=hi[k].max(p[k]); } }
    println!("bounds {lo:?} {hi:?} posedirs {}", model.posedirs.is_some());
    println!("mirror {}", model.mirror_index.is_some());
}
