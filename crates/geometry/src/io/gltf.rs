//! Binary glTF 2.0 (`.glb`), one mesh.
//!
//! Written (following the glTF 2.0 specification): a 12-byte header (`glTF`, version 2,
//! total length), a JSON chunk padded with spaces to 4 bytes, and a BIN chunk padded with
//! zeros. The BIN chunk holds, each in its own 4-byte-aligned buffer view, `POSITION`
//! (float VEC3, with the accessor `min`/`max` the specification requires), `NORMAL`
//! (float VEC3, unit length: zero normals are replaced by the area-weighted mesh normal),
//! `COLOR_0` (float VEC3 in [0, 1], linear as glTF specifies) and the indices (unsigned
//! int). One node, one scene, one material (white base colour, not metallic, fully rough)
//! so viewers (Blender, three.js) show the vertex colours as they are.
//!
//! With a [`Rig`] the mesh is skinned: `JOINTS_0` (unsigned byte VEC4) and `WEIGHTS_0`
//! (float VEC4) per vertex, the joints as nodes after the mesh node (translation and
//! rotation each, children by the parent table), a skin with the inverse bind matrices,
//! and optionally one animation (linear samplers: a rotation per joint, the root's
//! translation) over a shared time accessor with its `min`/`max`.
//!
//! Read: the triangle primitives of the first mesh, merged (node transforms are not
//! applied); float positions and normals; colours as float or normalised unsigned
//! byte/short, VEC3 or VEC4 (alpha dropped); indices of any unsigned type or none. The
//! buffer must be the GLB's BIN chunk; sparse accessors are not supported.

use std::io::Write;
use std::path::Path;

use serde_json::{json, Value};

use super::{check_for_writing, checked, read_bytes, write_atomically};
use crate::error::GeometryError;
use crate::mesh::TriMesh;
use crate::vec3::{self, Vec3};

/// `glTF` in little-endian.
pub const MAGIC: u32 = 0x4654_6C67;
/// Chunk type of the JSON chunk (`JSON`).
pub const CHUNK_JSON: u32 = 0x4E4F_534A;
/// Chunk type of the binary chunk (`BIN\0`).
pub const CHUNK_BIN: u32 = 0x004E_4942;

const FLOAT: u32 = 5126;
const UNSIGNED_BYTE: u32 = 5121;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const TRIANGLES: u64 = 4;

/// The two chunks of a GLB file.
#[derive(Debug, Clone, PartialEq)]
pub struct Glb {
    pub json: Value,
    /// The BIN chunk as stored (including its zero padding); empty if absent.
    pub bin: Vec<u8>,
}

/// Writes `mesh` to `path` as binary glTF (through a temporary file renamed into place).
pub fn write_glb(path: impl AsRef<Path>, mesh: &TriMesh) -> Result<(), GeometryError> {
    let path = path.as_ref();
    check_for_writing(path, mesh)?;
    let bytes = encode_glb(mesh)?;
    write_atomically(path, |w| w.write_all(&bytes))
}

/// The `.glb` bytes of `mesh` (checked first).
pub fn encode_glb(mesh: &TriMesh) -> Result<Vec<u8>, GeometryError> {
    encode_rigged_glb(mesh, None)
}

/// A skeleton that deforms the mesh by glTF skinning: the joints are nodes under their
/// parents, and a vertex moves as Σ wₖ · N(jₖ) · IBM(jₖ) · v with N a joint node's world
/// matrix. Invariants (checked on writing): parents precede their children and there is
/// one root, rotations are unit quaternions, each vertex's four weights are non-negative
/// and sum to 1, animation times increase.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub joint_names: Vec<String>,
    pub parents: Vec<Option<usize>>,
    /// Each joint's bind-pose transform relative to its parent: translation, and rotation
    /// as a unit quaternion (x, y, z, w).
    pub translations: Vec<Vec3>,
    pub rotations: Vec<[f32; 4]>,
    /// The inverse of each joint's bind-pose world matrix, column-major as glTF stores it.
    pub inverse_bind_matrices: Vec<[f32; 16]>,
    /// Per vertex, four joints and their weights.
    pub vertex_joints: Vec<[u8; 4]>,
    pub vertex_weights: Vec<[f32; 4]>,
    pub animation: Option<RigAnimation>,
}

/// A track over the joints: every joint's rotation and the root's translation per frame.
#[derive(Debug, Clone, PartialEq)]
pub struct RigAnimation {
    pub name: String,
    /// Seconds, increasing.
    pub times: Vec<f32>,
    /// `rotations[frame][joint]`, unit quaternions (x, y, z, w).
    pub rotations: Vec<Vec<[f32; 4]>>,
    /// The root joint's translation (relative to its parent, the scene) per frame.
    pub root_translations: Vec<Vec3>,
}

impl Rig {
    fn validate(&self, vertices: usize) -> Result<(), GeometryError> {
        let bad = |m: String| Err(GeometryError::Invalid(format!("rig: {m}")));
        let n = self.joint_names.len();
        if n == 0 || n > 255 {
            return bad(format!("{n} joints (1 to 255 are supported)"));
        }
        if self.parents.len() != n
            || self.translations.len() != n
            || self.rotations.len() != n
            || self.inverse_bind_matrices.len() != n
        {
            return bad("joint lists of different lengths".into());
        }
        if self.parents.iter().filter(|p| p.is_none()).count() != 1 || self.parents[0].is_some() {
            return bad("joint 0 must be the one root".into());
        }
        if let Some(j) = (0..n).find(|&j| self.parents[j].is_some_and(|p| p >= j)) {
            return bad(format!("joint {j}'s parent does not precede it"));
        }
        let unit = |q: &[f32; 4]| {
            let norm: f32 = q.iter().map(|v| v * v).sum::<f32>().sqrt();
            q.iter().all(|v| v.is_finite()) && (norm - 1.0).abs() < 1e-4
        };
        if !self.rotations.iter().all(unit) {
            return bad("a bind rotation is not a unit quaternion".into());
        }
        let finite = |v: &[f32]| v.iter().all(|x| x.is_finite());
        if !self.translations.iter().all(|t| finite(t))
            || !self.inverse_bind_matrices.iter().all(|m| finite(m))
        {
            return bad("a non-finite bind transform".into());
        }
        if self.vertex_joints.len() != vertices || self.vertex_weights.len() != vertices {
            return bad(format!(
                "joints and weights for {vertices} vertices expected"
            ));
        }
        for (v, (joints, weights)) in self
            .vertex_joints
            .iter()
            .zip(&self.vertex_weights)
            .enumerate()
        {
            let sum: f32 = weights.iter().sum();
            if joints.iter().any(|&j| j as usize >= n)
                || weights.iter().any(|w| !(w.is_finite() && *w >= 0.0))
                || (sum - 1.0).abs() > 1e-3
            {
                return bad(format!("vertex {v}: joints {joints:?} weights {weights:?}"));
            }
        }
        if let Some(a) = &self.animation {
            let frames = a.times.len();
            if frames == 0 || a.rotations.len() != frames || a.root_translations.len() != frames {
                return bad(
                    "an animation needs times, rotations and translations per frame".into(),
                );
            }
            if !a.times.windows(2).all(|t| t[1] > t[0]) || !finite(&a.times) {
                return bad("animation times must be finite and increasing".into());
            }
            if a.rotations
                .iter()
                .any(|r| r.len() != n || !r.iter().all(unit))
                || !a.root_translations.iter().all(|t| finite(t))
            {
                return bad("an animation frame has a bad rotation or translation".into());
            }
        }
        Ok(())
    }
}

/// Writes `mesh` deformed by `rig` (joints, weights, skeleton and any animation) as
/// binary glTF, through a temporary file renamed into place.
pub fn write_rigged_glb(
    path: impl AsRef<Path>,
    mesh: &TriMesh,
    rig: &Rig,
) -> Result<(), GeometryError> {
    let path = path.as_ref();
    check_for_writing(path, mesh)?;
    let bytes = encode_rigged_glb(mesh, Some(rig))?;
    write_atomically(path, |w| w.write_all(&bytes))
}

/// The `.glb` bytes of `mesh`, skinned to `rig` when given. The mesh is node 0 (a scene
/// root, as the specification asks of skinned meshes); joint j is node j + 1.
pub fn encode_rigged_glb(mesh: &TriMesh, rig: Option<&Rig>) -> Result<Vec<u8>, GeometryError> {
    mesh.validate()?;
    if let Some(rig) = rig {
        rig.validate(mesh.positions.len())?;
    }
    let mut bin = Vec::new();
    let mut views = Vec::new();
    let mut accessors = Vec::new();
    let mut attributes = serde_json::Map::new();

    // As f64 of the f32 values, so the JSON numbers are exactly the stored floats
    // whether a validator compares them as doubles or as floats.
    let (lo, hi) = mesh.bounds();
    let (lo, hi) = (lo.map(f64::from), hi.map(f64::from));
    let position = push_view(&mut bin, &mut views, ARRAY_BUFFER, floats(&mesh.positions));
    accessors.push(json!({
        "bufferView": position, "componentType": FLOAT, "count": mesh.positions.len(),
        "type": "VEC3", "min": lo, "max": hi,
    }));
    attributes.insert("POSITION".into(), json!(accessors.len() - 1));

    if let Some(normals) = &mesh.normals {
        let unit = unit_normals(mesh, normals);
        let view = push_view(&mut bin, &mut views, ARRAY_BUFFER, floats(&unit));
        accessors.push(json!({
            "bufferView": view, "componentType": FLOAT, "count": unit.len(), "type": "VEC3",
        }));
        attributes.insert("NORMAL".into(), json!(accessors.len() - 1));
    }
    if let Some(colors) = &mesh.colors {
        let clamped: Vec<Vec3> = colors
            .iter()
            .map(|c| c.map(|v| v.clamp(0.0, 1.0)))
            .collect();
        let view = push_view(&mut bin, &mut views, ARRAY_BUFFER, floats(&clamped));
        accessors.push(json!({
            "bufferView": view, "componentType": FLOAT, "count": clamped.len(), "type": "VEC3",
        }));
        attributes.insert("COLOR_0".into(), json!(accessors.len() - 1));
    }
    let indices: Vec<u8> = mesh
        .triangles
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let index_view = push_view(&mut bin, &mut views, ELEMENT_ARRAY_BUFFER, indices);
    accessors.push(json!({
        "bufferView": index_view, "componentType": UNSIGNED_INT,
        "count": mesh.triangles.len() * 3, "type": "SCALAR",
    }));
    let index_accessor = accessors.len() - 1;

    let mut nodes = vec![json!({ "mesh": 0, "name": "avatar" })];
    let mut scene_nodes = vec![0];
    let mut skins = Vec::new();
    let mut animations = Vec::new();
    if let Some(rig) = rig {
        let joints: Vec<u8> = rig.vertex_joints.iter().flatten().copied().collect();
        let view = push_view(&mut bin, &mut views, ARRAY_BUFFER, joints);
        accessors.push(json!({
            "bufferView": view, "componentType": UNSIGNED_BYTE,
            "count": rig.vertex_joints.len(), "type": "VEC4",
        }));
        attributes.insert("JOINTS_0".into(), json!(accessors.len() - 1));
        let weights: Vec<u8> = rig
            .vertex_weights
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = push_view(&mut bin, &mut views, ARRAY_BUFFER, weights);
        accessors.push(json!({
            "bufferView": view, "componentType": FLOAT,
            "count": rig.vertex_weights.len(), "type": "VEC4",
        }));
        attributes.insert("WEIGHTS_0".into(), json!(accessors.len() - 1));
        let matrices: Vec<u8> = rig
            .inverse_bind_matrices
            .iter()
            .flatten()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let view = push_untargeted_view(&mut bin, &mut views, matrices);
        accessors.push(json!({
            "bufferView": view, "componentType": FLOAT,
            "count": rig.inverse_bind_matrices.len(), "type": "MAT4",
        }));
        let matrices_accessor = accessors.len() - 1;
        let n = rig.joint_names.len();
        for j in 0..n {
            let children: Vec<usize> = (0..n)
                .filter(|&c| rig.parents[c] == Some(j))
                .map(|c| c + 1)
                .collect();
            let mut node = json!({
                "name": rig.joint_names[j],
                "translation": rig.translations[j].map(f64::from),
                "rotation": rig.rotations[j].map(f64::from),
            });
            if !children.is_empty() {
                node["children"] = json!(children);
            }
            nodes.push(node);
        }
        nodes[0]["skin"] = json!(0);
        scene_nodes.push(1);
        skins.push(json!({
            "inverseBindMatrices": matrices_accessor,
            "joints": (1..=n).collect::<Vec<_>>(),
            "skeleton": 1,
        }));
        if let Some(a) = &rig.animation {
            let times: Vec<u8> = a.times.iter().flat_map(|t| t.to_le_bytes()).collect();
            let view = push_untargeted_view(&mut bin, &mut views, times);
            let (first, last) = (a.times[0] as f64, a.times[a.times.len() - 1] as f64);
            accessors.push(json!({
                "bufferView": view, "componentType": FLOAT, "count": a.times.len(),
                "type": "SCALAR", "min": [first], "max": [last],
            }));
            let input = accessors.len() - 1;
            let mut samplers = Vec::new();
            let mut channels = Vec::new();
            for j in 0..n {
                let values: Vec<u8> = a
                    .rotations
                    .iter()
                    .flat_map(|frame| frame[j])
                    .flat_map(|v| v.to_le_bytes())
                    .collect();
                let view = push_untargeted_view(&mut bin, &mut views, values);
                accessors.push(json!({
                    "bufferView": view, "componentType": FLOAT, "count": a.times.len(), "type": "VEC4",
                }));
                samplers.push(json!({ "input": input, "output": accessors.len() - 1, "interpolation": "LINEAR" }));
                channels.push(json!({ "sampler": samplers.len() - 1, "target": { "node": j + 1, "path": "rotation" } }));
            }
            let view = push_untargeted_view(&mut bin, &mut views, floats(&a.root_translations));
            accessors.push(json!({
                "bufferView": view, "componentType": FLOAT, "count": a.times.len(), "type": "VEC3",
            }));
            samplers.push(
                json!({ "input": input, "output": accessors.len() - 1, "interpolation": "LINEAR" }),
            );
            channels.push(json!({ "sampler": samplers.len() - 1, "target": { "node": 1, "path": "translation" } }));
            animations.push(json!({ "name": a.name, "samplers": samplers, "channels": channels }));
        }
    }

    let mut document = json!({
        "asset": { "version": "2.0", "generator": "avatargen" },
        "scene": 0,
        "scenes": [{ "nodes": scene_nodes }],
        "nodes": nodes,
        "meshes": [{
            "name": "avatar",
            "primitives": [{
                "attributes": attributes, "indices": index_accessor,
                "material": 0, "mode": TRIANGLES,
            }],
        }],
        "materials": [{
            "name": "vertex_colours",
            "pbrMetallicRoughness": {
                "baseColorFactor": [1.0, 1.0, 1.0, 1.0],
                "metallicFactor": 0.0,
                "roughnessFactor": 1.0,
            },
        }],
        "buffers": [{ "byteLength": bin.len() }],
        "bufferViews": views,
        "accessors": accessors,
    });
    if !skins.is_empty() {
        document["skins"] = json!(skins);
    }
    if !animations.is_empty() {
        document["animations"] = json!(animations);
    }
    let json_bytes = serde_json::to_vec(&document)
        .map_err(|e| GeometryError::Invalid(format!("glTF JSON: {e}")))?;
    glb_container(json_bytes, bin)
}

/// Appends `data` to the buffer as a new 4-byte-aligned buffer view; returns its index.
fn push_view(bin: &mut Vec<u8>, views: &mut Vec<Value>, target: u32, data: Vec<u8>) -> usize {
    pad_to_four(bin, 0);
    views.push(json!({
        "buffer": 0, "byteOffset": bin.len(), "byteLength": data.len(), "target": target,
    }));
    bin.extend(data);
    views.len() - 1
}

/// As [`push_view`] for data that is not a vertex attribute or index list (inverse bind
/// matrices, animation tracks): glTF gives such views no target.
fn push_untargeted_view(bin: &mut Vec<u8>, views: &mut Vec<Value>, data: Vec<u8>) -> usize {
    pad_to_four(bin, 0);
    views.push(json!({ "buffer": 0, "byteOffset": bin.len(), "byteLength": data.len() }));
    bin.extend(data);
    views.len() - 1
}

fn floats(values: &[Vec3]) -> Vec<u8> {
    values
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// Unit normals as the specification requires: normalised, with the mesh's own
/// area-weighted normal (or +Z) where the given one is zero.
fn unit_normals(mesh: &TriMesh, normals: &[Vec3]) -> Vec<Vec3> {
    let needs_fallback = normals.iter().any(|n| vec3::norm_squared(*n) == 0.0);
    let fallback = if needs_fallback {
        mesh.vertex_normals()
    } else {
        Vec::new()
    };
    normals
        .iter()
        .enumerate()
        .map(|(index, &n)| {
            if vec3::norm_squared(n) > 0.0 {
                vec3::normalize(n)
            } else {
                match fallback.get(index) {
                    Some(&f) if vec3::norm_squared(f) > 0.0 => f,
                    _ => [0.0, 0.0, 1.0],
                }
            }
        })
        .collect()
}

fn pad_to_four(bytes: &mut Vec<u8>, fill: u8) {
    while !bytes.len().is_multiple_of(4) {
        bytes.push(fill);
    }
}

/// Header + JSON chunk (space padded) + BIN chunk (zero padded).
fn glb_container(mut json_bytes: Vec<u8>, mut bin: Vec<u8>) -> Result<Vec<u8>, GeometryError> {
    pad_to_four(&mut json_bytes, b' ');
    pad_to_four(&mut bin, 0);
    let total = 12 + 8 + json_bytes.len() + 8 + bin.len();
    let total = u32::try_from(total)
        .map_err(|_| GeometryError::Invalid(format!("glb of {total} bytes exceeds 4 GiB")))?;
    let mut out = Vec::with_capacity(total as usize);
    out.extend(MAGIC.to_le_bytes());
    out.extend(2u32.to_le_bytes());
    out.extend(total.to_le_bytes());
    out.extend((json_bytes.len() as u32).to_le_bytes());
    out.extend(CHUNK_JSON.to_le_bytes());
    out.extend(json_bytes);
    out.extend((bin.len() as u32).to_le_bytes());
    out.extend(CHUNK_BIN.to_le_bytes());
    out.extend(bin);
    Ok(out)
}

impl Glb {
    /// Splits `.glb` bytes into the JSON document and the BIN chunk, checking the header
    /// (magic, version 2, length) and the chunk layout (4-byte aligned, JSON first).
    pub fn parse(bytes: &[u8]) -> Result<Glb, GeometryError> {
        parse_container(bytes).map_err(GeometryError::Invalid)
    }
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let raw = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([raw[0], raw[1], raw[2], raw[3]]))
}

fn parse_container(bytes: &[u8]) -> Result<Glb, String> {
    let word = |at: usize, what: &str| {
        read_u32(bytes, at).ok_or_else(|| format!("file ends inside the {what}"))
    };
    if word(0, "header")? != MAGIC {
        return Err("not a binary glTF file (magic is not 'glTF')".to_string());
    }
    let version = word(4, "header")?;
    if version != 2 {
        return Err(format!("glTF version {version}, only 2 is supported"));
    }
    let length = word(8, "header")? as usize;
    if length != bytes.len() {
        return Err(format!(
            "header says {length} bytes but the file has {}",
            bytes.len()
        ));
    }
    let mut offset = 12;
    let mut json_chunk = None;
    let mut bin = None;
    while offset < bytes.len() {
        let size = word(offset, "chunk header")? as usize;
        let kind = word(offset + 4, "chunk header")?;
        let start = offset + 8;
        let end = start
            .checked_add(size)
            .filter(|&e| e <= bytes.len())
            .ok_or_else(|| format!("chunk at byte {offset} runs past the end of the file"))?;
        if !size.is_multiple_of(4) {
            return Err(format!(
                "chunk at byte {offset} is not 4-byte aligned ({size} bytes)"
            ));
        }
        match kind {
            CHUNK_JSON if offset == 12 => json_chunk = Some(&bytes[start..end]),
            CHUNK_JSON => return Err("JSON chunk must come first, and only once".to_string()),
            CHUNK_BIN if bin.is_none() && json_chunk.is_some() => {
                bin = Some(bytes[start..end].to_vec())
            }
            CHUNK_BIN => return Err("BIN chunk must follow the JSON chunk, once".to_string()),
            // The specification says readers ignore chunks of unknown types.
            _ => {}
        }
        offset = end;
    }
    let json_chunk = json_chunk.ok_or_else(|| "no JSON chunk".to_string())?;
    let json = serde_json::from_slice(json_chunk).map_err(|e| format!("JSON chunk: {e}"))?;
    Ok(Glb {
        json,
        bin: bin.unwrap_or_default(),
    })
}

/// Reads the first mesh of a `.glb` file (see the module documentation).
pub fn read_glb(path: impl AsRef<Path>) -> Result<TriMesh, GeometryError> {
    let path = path.as_ref();
    let bytes = read_bytes(path)?;
    let glb = parse_container(&bytes).map_err(|m| GeometryError::file(path, m))?;
    let mesh = decode_mesh(&glb).map_err(|m| GeometryError::file(path, m))?;
    checked(path, mesh)
}

/// The merged triangle primitives of the document's first mesh.
fn decode_mesh(glb: &Glb) -> Result<TriMesh, String> {
    let primitives = glb.json["meshes"][0]["primitives"]
        .as_array()
        .ok_or_else(|| "no meshes[0].primitives".to_string())?;
    let mut mesh = TriMesh::default();
    let mut normals: Vec<Vec3> = Vec::new();
    let mut colors: Vec<Vec3> = Vec::new();
    let (mut all_normals, mut all_colors) = (true, true);
    for (p, primitive) in primitives.iter().enumerate() {
        let at = |m: String| format!("meshes[0].primitives[{p}]: {m}");
        let mode = primitive["mode"].as_u64().unwrap_or(TRIANGLES);
        if mode != TRIANGLES {
            return Err(at(format!("mode {mode} is not triangles (4)")));
        }
        let attributes = &primitive["attributes"];
        let position_accessor = attributes["POSITION"]
            .as_u64()
            .ok_or_else(|| at("no POSITION attribute".to_string()))?;
        let positions = read_vec3(glb, position_accessor, false).map_err(at)?;
        let base = mesh.positions.len();
        let count = positions.len();
        match attributes["NORMAL"].as_u64() {
            Some(a) => normals.extend(read_vec3(glb, a, false).map_err(at)?),
            None => all_normals = false,
        }
        match attributes["COLOR_0"].as_u64() {
            Some(a) => colors.extend(read_vec3(glb, a, true).map_err(at)?),
            None => all_colors = false,
        }
        let indices: Vec<u64> = match primitive["indices"].as_u64() {
            Some(a) => read_indices(glb, a).map_err(at)?,
            None => (0..count as u64).collect(),
        };
        if !indices.len().is_multiple_of(3) {
            return Err(at(format!(
                "{} indices is not a multiple of 3",
                indices.len()
            )));
        }
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= count) {
            return Err(at(format!(
                "index {bad} but the primitive has {count} vertices"
            )));
        }
        mesh.positions.extend(positions);
        let offset = |i: u64| (base as u64 + i) as u32;
        mesh.triangles.extend(
            indices
                .chunks_exact(3)
                .map(|t| [offset(t[0]), offset(t[1]), offset(t[2])]),
        );
        // Attribute counts must match POSITION's (checked by the accessor reader's count).
        if all_normals && normals.len() != mesh.positions.len()
            || all_colors && colors.len() != mesh.positions.len()
        {
            return Err(at(
                "NORMAL or COLOR_0 count differs from POSITION's".to_string()
            ));
        }
    }
    mesh.normals = all_normals.then_some(normals);
    mesh.colors = all_colors.then_some(colors);
    Ok(mesh)
}

/// An accessor's data: components, their type, and the byte range of every element.
struct AccessorData<'a> {
    component_type: u32,
    components: usize,
    normalized: bool,
    count: usize,
    bytes: &'a [u8],
    stride: usize,
}

fn accessor(glb: &Glb, index: u64) -> Result<AccessorData<'_>, String> {
    let at = |m: String| format!("accessors[{index}]: {m}");
    let a = &glb.json["accessors"][index as usize];
    if !a.is_object() {
        return Err(at("missing".to_string()));
    }
    if a.get("sparse").is_some() {
        return Err(at("sparse accessors are not supported".to_string()));
    }
    let component_type = a["componentType"].as_u64().unwrap_or(0) as u32;
    let component_size = match component_type {
        5120 | UNSIGNED_BYTE => 1,
        5122 | UNSIGNED_SHORT => 2,
        UNSIGNED_INT | FLOAT => 4,
        other => return Err(at(format!("unknown componentType {other}"))),
    };
    let components = match a["type"].as_str().unwrap_or("") {
        "SCALAR" => 1,
        "VEC2" => 2,
        "VEC3" => 3,
        "VEC4" => 4,
        other => return Err(at(format!("unsupported type '{other}'"))),
    };
    let count = a["count"]
        .as_u64()
        .ok_or_else(|| at("no count".to_string()))? as usize;
    let view_index = a["bufferView"]
        .as_u64()
        .ok_or_else(|| at("no bufferView".to_string()))?;
    let view = &glb.json["bufferViews"][view_index as usize];
    if view["buffer"].as_u64() != Some(0) || glb.json["buffers"][0].get("uri").is_some() {
        return Err(at(
            "data must be in the GLB's BIN chunk (buffer 0)".to_string()
        ));
    }
    let view_offset = view["byteOffset"].as_u64().unwrap_or(0) as usize;
    let view_length = view["byteLength"]
        .as_u64()
        .ok_or_else(|| at(format!("bufferViews[{view_index}] has no byteLength")))?
        as usize;
    let element_size = component_size * components;
    let stride = view["byteStride"].as_u64().unwrap_or(element_size as u64) as usize;
    let accessor_offset = a["byteOffset"].as_u64().unwrap_or(0) as usize;
    let view_end = view_offset
        .checked_add(view_length)
        .filter(|&e| e <= glb.bin.len())
        .ok_or_else(|| at(format!("bufferViews[{view_index}] runs past the BIN chunk")))?;
    let needed = if count == 0 {
        0
    } else {
        stride
            .checked_mul(count - 1)
            .and_then(|v| v.checked_add(element_size))
            .and_then(|v| v.checked_add(accessor_offset))
            .ok_or_else(|| at("size overflows".to_string()))?
    };
    if stride < element_size || needed > view_length {
        return Err(at(format!(
            "{count} elements of {element_size} bytes (stride {stride}) do not fit bufferViews[{view_index}]"
        )));
    }
    Ok(AccessorData {
        component_type,
        components,
        normalized: a["normalized"].as_bool().unwrap_or(false),
        count,
        bytes: &glb.bin[view_offset + accessor_offset..view_end],
        stride,
    })
}

/// Component `c` of element `e`, as f64 (normalised integers mapped to [0, 1]).
fn component(data: &AccessorData, e: usize, c: usize) -> f64 {
    let size = match data.component_type {
        5120 | UNSIGNED_BYTE => 1,
        5122 | UNSIGNED_SHORT => 2,
        _ => 4,
    };
    let at = e * data.stride + c * size;
    let b = &data.bytes[at..at + size];
    let raw = match data.component_type {
        5120 => b[0] as i8 as f64,
        UNSIGNED_BYTE => b[0] as f64,
        5122 => i16::from_le_bytes([b[0], b[1]]) as f64,
        UNSIGNED_SHORT => u16::from_le_bytes([b[0], b[1]]) as f64,
        UNSIGNED_INT => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
        _ => f32::from_le_bytes([b[0], b[1], b[2], b[3]]) as f64,
    };
    if data.normalized {
        let scale = match data.component_type {
            5120 => 127.0,
            UNSIGNED_BYTE => 255.0,
            5122 => 32767.0,
            UNSIGNED_SHORT => 65535.0,
            _ => 1.0,
        };
        (raw / scale).max(-1.0)
    } else {
        raw
    }
}

fn read_vec3(glb: &Glb, index: u64, colour: bool) -> Result<Vec<Vec3>, String> {
    let data = accessor(glb, index)?;
    let float_ok = data.component_type == FLOAT;
    let colour_ok =
        colour && data.normalized && matches!(data.component_type, UNSIGNED_BYTE | UNSIGNED_SHORT);
    let components_ok = data.components == 3 || (colour && data.components == 4);
    if !(components_ok && (float_ok || colour_ok)) {
        return Err(format!(
            "accessors[{index}]: expected float VEC3{}",
            if colour {
                " or VEC4, or normalised unsigned byte/short"
            } else {
                ""
            }
        ));
    }
    (0..data.count)
        .map(|e| {
            let v: Vec3 = std::array::from_fn(|c| component(&data, e, c) as f32);
            if v.iter().all(|x| x.is_finite()) {
                Ok(v)
            } else {
                Err(format!(
                    "accessors[{index}]: element {e} is not finite: {v:?}"
                ))
            }
        })
        .collect()
}

fn read_indices(glb: &Glb, index: u64) -> Result<Vec<u64>, String> {
    let data = accessor(glb, index)?;
    if data.components != 1
        || !matches!(
            data.component_type,
            UNSIGNED_BYTE | UNSIGNED_SHORT | UNSIGNED_INT
        )
        || data.normalized
    {
        return Err(format!(
            "accessors[{index}]: indices must be unsigned SCALAR"
        ));
    }
    Ok((0..data.count)
        .map(|e| component(&data, e, 0) as u64)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn container_errors() {
        assert!(parse_container(b"glTF").is_err());
        let mut bytes = glb_container(b"{}".to_vec(), vec![1, 2, 3]).unwrap();
        assert_eq!(bytes.len() % 4, 0);
        assert!(parse_container(&bytes).is_ok());
        bytes.pop();
        assert!(parse_container(&bytes).unwrap_err().contains("header says"));
    }
}
