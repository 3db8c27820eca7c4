//! Small SMPL-format models made from scratch, for tests here and in dependent crates.
//! Writing them through the real `.npz` path keeps the loader under test too.

use crate::skeleton::{MIRROR_JOINT, NUM_JOINTS, PARENTS};
use npyz::WriterBuilder;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::path::Path;

/// Arrays of an SMPL-format model, flat in C order.
#[derive(Debug, Clone)]
pub struct ModelArrays {
    pub num_vertices: usize,
    pub num_betas: usize,
    pub v_template: Vec<f64>,
    pub faces: Vec<i64>,
    /// (V, 3, B)
    pub shapedirs: Vec<f64>,
    /// (V, 3, 207), the official layout.
    pub posedirs: Option<Vec<f64>>,
    /// (24, V) when `Some`; otherwise `j_template` + `j_shapedirs` are written.
    pub j_regressor: Option<Vec<f64>>,
    pub j_template: Vec<f64>,
    pub j_shapedirs: Vec<f64>,
    /// (V, 24)
    pub weights: Vec<f64>,
    /// Extra or replacement arrays (name, shape, data), for malformed-file tests.
    pub overrides: Vec<(String, Vec<u64>, Vec<f64>)>,
    /// Keys left out, for malformed-file tests.
    pub omit: Vec<String>,
    /// The integer type the faces `f` are written in: `i64` (default), `i8` or `u8`.
    pub face_type: &'static str,
}

/// A random model: vertices in a body-sized box, 1–3 joints per vertex, a regressor with
/// positive rows summing to one, small shape and (optionally) pose blend shapes.
pub fn random_model(
    seed: u64,
    num_vertices: usize,
    num_betas: usize,
    posedirs: bool,
) -> ModelArrays {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let v_template: Vec<f64> = (0..num_vertices * 3)
        .map(|_| rng.gen_range(-0.8..0.8))
        .collect();
    let faces = strip_faces(num_vertices);
    let shapedirs = (0..num_vertices * 3 * num_betas)
        .map(|_| rng.gen_range(-0.05..0.05))
        .collect();
    let posedirs = posedirs.then(|| {
        (0..num_vertices * 3 * 207)
            .map(|_| rng.gen_range(-0.01..0.01))
            .collect()
    });
    // Each joint regressed from 4 random vertices; each vertex skinned to 1-3 joints.
    let j_regressor = sparse_rows(&mut rng, NUM_JOINTS, num_vertices, |_| 4);
    let weights = sparse_rows(&mut rng, num_vertices, NUM_JOINTS, |rng| {
        rng.gen_range(1..=3)
    });
    ModelArrays {
        num_vertices,
        num_betas,
        v_template,
        faces,
        shapedirs,
        posedirs,
        j_regressor: Some(j_regressor),
        j_template: vec![],
        j_shapedirs: vec![],
        weights,
        overrides: vec![],
        omit: vec![],
        face_type: "i64",
    }
}

/// Joint positions of a plausible standing skeleton (left side at +x), mirror-symmetric.
/// A triangle strip over the vertices in order: (t, t + 1, t + 2), flat.
fn strip_faces(num_vertices: usize) -> Vec<i64> {
    (0..num_vertices.saturating_sub(2) as i64)
        .flat_map(|t| [t, t + 1, t + 2])
        .collect()
}

/// A (rows, columns) row-major matrix whose rows each sum to 1 over a few random
/// columns (`count` of them, drawn per row, repeats adding up).
fn sparse_rows(
    rng: &mut ChaCha8Rng,
    rows: usize,
    columns: usize,
    mut count: impl FnMut(&mut ChaCha8Rng) -> usize,
) -> Vec<f64> {
    let mut m = vec![0.0; rows * columns];
    for row in m.chunks_exact_mut(columns) {
        let mut total = 0.0;
        for _ in 0..count(rng) {
            let c = rng.gen_range(0..columns);
            let w: f64 = rng.gen_range(0.1..1.0);
            row[c] += w;
            total += w;
        }
        row.iter_mut().for_each(|v| *v /= total);
    }
    m
}

pub fn symmetric_joints() -> [[f64; 3]; NUM_JOINTS] {
    let mut j = [[0.0; 3]; NUM_JOINTS];
    let left: [(usize, [f64; 3]); 9] = [
        (1, [0.08, -0.08, 0.0]),
        (4, [0.10, -0.45, 0.01]),
        (7, [0.10, -0.85, -0.03]),
        (10, [0.11, -0.92, 0.10]),
        (13, [0.07, 0.40, -0.01]),
        (16, [0.17, 0.42, -0.02]),
        (18, [0.43, 0.42, -0.03]),
        (20, [0.68, 0.42, -0.02]),
        (22, [0.76, 0.42, -0.02]),
    ];
    for (index, p) in left {
        j[index] = p;
        j[MIRROR_JOINT[index]] = [-p[0], p[1], p[2]];
    }
    j[3] = [0.0, 0.10, -0.01];
    j[6] = [0.0, 0.22, 0.0];
    j[9] = [0.0, 0.28, 0.01];
    j[12] = [0.0, 0.50, -0.01];
    j[15] = [0.0, 0.58, 0.02];
    j
}

/// A mirror-symmetric model (vertex 2i+1 mirrors vertex 2i, weights swapped with the
/// joints), joints given as `j_template` + `j_shapedirs`, shape directions symmetric.
pub fn symmetric_model(seed: u64, half_vertices: usize, num_betas: usize) -> ModelArrays {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let joints = symmetric_joints();
    let num_vertices = 2 * half_vertices;
    let mut v_template = vec![0.0; num_vertices * 3];
    let mut weights = vec![0.0; num_vertices * NUM_JOINTS];
    let mut shapedirs = vec![0.0; num_vertices * 3 * num_betas];
    for i in 0..half_vertices {
        // Near a random joint, skinned mostly to it and its parent.
        let j = rng.gen_range(1..NUM_JOINTS);
        let p = PARENTS[j].unwrap_or(0);
        let offset: [f64; 3] = [0, 1, 2].map(|_| rng.gen_range(-0.05..0.05));
        let w: f64 = rng.gen_range(0.3..1.0);
        let (a, b) = (2 * i, 2 * i + 1);
        for k in 0..3 {
            v_template[3 * a + k] = joints[j][k] + offset[k];
        }
        v_template[3 * b] = -v_template[3 * a];
        v_template[3 * b + 1] = v_template[3 * a + 1];
        v_template[3 * b + 2] = v_template[3 * a + 2];
        weights[a * NUM_JOINTS + j] += w;
        weights[a * NUM_JOINTS + p] += 1.0 - w;
        weights[b * NUM_JOINTS + MIRROR_JOINT[j]] += w;
        weights[b * NUM_JOINTS + MIRROR_JOINT[p]] += 1.0 - w;
        for beta in 0..num_betas {
            let d: [f64; 3] = [0, 1, 2].map(|_| rng.gen_range(-0.03..0.03));
            for k in 0..3 {
                let sign = if k == 0 { -1.0 } else { 1.0 };
                shapedirs[(3 * a + k) * num_betas + beta] = d[k];
                shapedirs[(3 * b + k) * num_betas + beta] = sign * d[k];
            }
        }
    }
    let faces = strip_faces(num_vertices);
    ModelArrays {
        num_vertices,
        num_betas,
        v_template,
        faces,
        shapedirs,
        posedirs: None,
        j_regressor: None,
        j_template: joints.iter().flatten().copied().collect(),
        j_shapedirs: vec![0.0; NUM_JOINTS * 3 * num_betas],
        weights,
        overrides: vec![],
        omit: vec![],
        face_type: "i64",
    }
}

/// Writes `arrays` as an SMPL-format `.npz` (float64, kintree as int64 with −1 root).
pub fn write_model_npz(path: &Path, arrays: &ModelArrays) -> std::io::Result<()> {
    let v = arrays.num_vertices as u64;
    let b = arrays.num_betas as u64;
    let j = NUM_JOINTS as u64;
    let mut entries: Vec<(String, Vec<u64>, Vec<f64>)> = vec![
        ("v_template".into(), vec![v, 3], arrays.v_template.clone()),
        (
            "f".into(),
            vec![arrays.faces.len() as u64 / 3, 3],
            arrays.faces.iter().map(|&i| i as f64).collect(),
        ),
        ("shapedirs".into(), vec![v, 3, b], arrays.shapedirs.clone()),
        ("weights".into(), vec![v, j], arrays.weights.clone()),
    ];
    if let Some(p) = &arrays.posedirs {
        entries.push(("posedirs".into(), vec![v, 3, 207], p.clone()));
    }
    match &arrays.j_regressor {
        Some(r) => entries.push(("J_regressor".into(), vec![j, v], r.clone())),
        None => {
            entries.push(("j_template".into(), vec![j, 3], arrays.j_template.clone()));
            entries.push((
                "j_shapedirs".into(),
                vec![j, 3, b],
                arrays.j_shapedirs.clone(),
            ));
        }
    }
    let mut kintree: Vec<f64> = PARENTS
        .iter()
        .map(|p| p.map_or(-1.0, |p| p as f64))
        .collect();
    kintree.extend((0..NUM_JOINTS).map(|i| i as f64));
    entries.push(("kintree_table".into(), vec![2, j], kintree));
    for (name, shape, data) in &arrays.overrides {
        entries.retain(|(n, _, _)| n != name);
        entries.push((name.clone(), shape.clone(), data.clone()));
    }
    entries.retain(|(n, _, _)| !arrays.omit.contains(n));
    let mut npz = npyz::npz::NpzWriter::create(path)?;
    for (name, shape, data) in entries {
        if name == "f" && arrays.face_type == "i8" {
            let ints: Vec<i8> = data.iter().map(|&x| x as i8).collect();
            write_array(&mut npz, &name, &shape, ints)?;
        } else if name == "f" && arrays.face_type == "u8" {
            // As numpy's astype(uint8): indices past 255 wrap.
            let ints: Vec<u8> = data.iter().map(|&x| (x as i64 & 0xff) as u8).collect();
            write_array(&mut npz, &name, &shape, ints)?;
        } else if name == "f" || name == "kintree_table" {
            let ints: Vec<i64> = data.iter().map(|&x| x as i64).collect();
            write_array(&mut npz, &name, &shape, ints)?;
        } else {
            write_array(&mut npz, &name, &shape, data)?;
        }
    }
    Ok(())
}

/// One array of an `.npz` in its element type.
fn write_array<T: npyz::AutoSerialize, W: std::io::Write + std::io::Seek>(
    npz: &mut npyz::npz::NpzWriter<W>,
    name: &str,
    shape: &[u64],
    data: Vec<T>,
) -> std::io::Result<()> {
    let mut w = npz
        .array::<T>(name, Default::default())?
        .default_dtype()
        .shape(shape)
        .begin_nd()?;
    w.extend(data)?;
    w.finish()
}
