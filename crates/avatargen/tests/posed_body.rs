//! Posed bodies rebuild the spatial structures of earlier batches in place: the answers
//! must be those of structures built fresh for the same pose.

use avatargen::model::body_context::{BodyContext, PosedBodies};
use avatargen_body::BodyModel;
use avatargen_geometry::bvh::SignedDistanceOptions;
use avatargen_geometry::vec3::Vec3;
use tch::Tensor;

fn body_vectors(names: &[&str], shift: f32) -> Tensor {
    let rows: Vec<Tensor> = names
        .iter()
        .map(|name| {
            let mut pose = avatargen_body::assets::asset_pose(name).unwrap();
            pose.transl = [shift, 0.0, 0.0];
            Tensor::from_slice(&pose.to_vector())
        })
        .collect();
    Tensor::stack(&rows, 0)
}

/// Points around the bodies, on a fixed lattice (no random stream involved).
fn probes(bounds: (Vec3, Vec3)) -> Vec<Vec3> {
    let (lo, hi) = bounds;
    let mut points = Vec::new();
    for i in 0..12 {
        for j in 0..12 {
            for k in 0..6 {
                let t = |a: usize, n: usize, axis: usize| {
                    let f = (a as f32 + 0.37) / n as f32;
                    lo[axis] - 0.1 + f * (hi[axis] - lo[axis] + 0.2)
                };
                points.push([t(i, 12, 0), t(j, 12, 1), t(k, 6, 2)]);
            }
        }
    }
    points
}

#[test]
fn recycled_structures_answer_as_fresh_ones() {
    let model = || BodyModel::load_named("default").unwrap();
    let pooled = BodyContext::new(model()).unwrap();
    let fresh = BodyContext::new(model()).unwrap();
    // One body, then three (one recycled, two new), then two (both recycled).
    drop(PosedBodies::new(&pooled, &body_vectors(&["walk"], 0.0)).unwrap());
    let earlier =
        PosedBodies::new(&pooled, &body_vectors(&["squat", "wave", "t_pose"], 0.2)).unwrap();
    // Queries fill the structures' lazily computed data (sign, winding numbers), which a
    // rebuild for the next pose must not keep.
    for (b, bvh) in earlier.bvhs.iter().enumerate() {
        bvh.signed_distances(
            &probes(earlier.bounds[b]),
            &SignedDistanceOptions::default(),
        )
        .unwrap();
    }
    drop(earlier);
    let batch = body_vectors(&["contrapposto", "a_pose"], -0.1);
    let recycled = PosedBodies::new(&pooled, &batch).unwrap();
    let reference = PosedBodies::new(&fresh, &batch).unwrap();
    for b in 0..2 {
        assert_eq!(recycled.bounds[b], reference.bounds[b]);
        let points = probes(reference.bounds[b]);
        assert_eq!(
            recycled.trees[b].knn_batch(&points, 4, Some(0.2)).unwrap(),
            reference.trees[b].knn_batch(&points, 4, Some(0.2)).unwrap(),
            "body {b}: k-NN"
        );
        let options = SignedDistanceOptions::default();
        assert_eq!(
            recycled.bvhs[b]
                .signed_distances(&points, &options)
                .unwrap(),
            reference.bvhs[b]
                .signed_distances(&points, &options)
                .unwrap(),
            "body {b}: signed distances"
        );
    }
}

#[test]
fn a_bad_label_is_an_error_and_the_next_batch_still_works() {
    let context = BodyContext::new(BodyModel::load_named("default").unwrap()).unwrap();
    drop(PosedBodies::new(&context, &body_vectors(&["walk", "wave"], 0.0)).unwrap());
    let bad = body_vectors(&["walk", "wave"], 0.0);
    let _ = bad.get(1).get(0).fill_(f64::NAN);
    let error = PosedBodies::new(&context, &bad)
        .err()
        .expect("a NaN label is an error");
    assert!(format!("{error:#}").contains("posed body"), "{error:#}");
    let good = PosedBodies::new(&context, &body_vectors(&["squat", "walk"], 0.1)).unwrap();
    assert_eq!(good.batch_size(), 2);
}
