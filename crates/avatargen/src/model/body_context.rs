//! The posed bodies of a batch: the body model's forward pass on tensors, plus the CPU
//! spatial structures (k-d tree over vertices, BVH over triangles) the canonical mapping
//! and the body SDF query. Rebuilt for every batch, since every sample has its own pose.

use super::device_geometry::{DeviceBody, GridSpec};
use anyhow::{Context, Result};
use avatargen_body::tensors::tensor_to_points;
use avatargen_body::{BodyModel, BodyOutput, BodyParams, CanonicalBody};
use avatargen_geometry::bvh::{Bvh, MeshTopology};
use avatargen_geometry::kdtree::KdTree;
use avatargen_geometry::vec3::{self, Vec3};
use avatargen_geometry::TriMesh;
use rayon::prelude::*;
use std::sync::{Arc, Mutex};
use tch::{Device, Kind, Tensor};

/// One body's spatial structures, kept between batches so the next pose rebuilds them
/// in place: no allocation and no mesh validation beyond the finiteness the rebuilds
/// check (the triangles are the model's, checked once when the topology was built):
/// a rebuild is cheaper than a fresh build (`cargo bench -p avatargen-geometry --
/// build/bvh`).
#[derive(Debug)]
struct BodySpatial {
    tree: KdTree,
    bvh: Bvh,
    mesh: TriMesh,
}

/// Structures returned by dropped [`PosedBodies`], shared by everything posing bodies
/// with one context (the training loop, the renderers of `generate` and the demo).
type SpatialPool = Arc<Mutex<Vec<BodySpatial>>>;

/// At most this many idle structures are kept (a few batches' worth).
const POOL_LIMIT: usize = 64;

/// What every batch shares: the body model, the canonical body, the mesh topology, and
/// the skinning weights as a tensor on the model's device.
#[derive(Debug)]
pub struct BodyContext {
    pub model: BodyModel,
    pub canonical: CanonicalBody,
    pub topology: Arc<MeshTopology>,
    /// Longest edge of the rest template, metres: bounds how much farther the nearest
    /// vertex can be than the nearest surface point (for culling by vertex distance).
    pub max_edge_length: f32,
    /// BVH of the canonical body (prior in canonical space, canonical meshes).
    pub canonical_bvh: Bvh,
    /// The model's triangles, (F, 3) int64 on its device (the device geometry backend
    /// builds each posed body's SDF grid from them).
    pub faces: Tensor,
    pool: SpatialPool,
}

impl BodyContext {
    pub fn new(model: BodyModel) -> Result<Self> {
        let canonical = CanonicalBody::new(&model);
        let canonical_mesh =
            TriMesh::new(tensor_to_points(&canonical.vertices), model.faces.clone())
                .with_context(|| format!("{}: canonical body mesh", model.source))?;
        let topology = Arc::new(MeshTopology::new(&canonical_mesh)?);
        let canonical_bvh = Bvh::build_with_topology(&canonical_mesh, topology.clone())?;
        let rest = tensor_to_points(&model.v_template);
        let max_edge_length = model
            .faces
            .iter()
            .flat_map(|t| [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])])
            .map(|(a, b)| vec3::norm(vec3::sub(rest[a as usize], rest[b as usize])))
            .fold(0.0f32, f32::max);
        let faces = faces_tensor(&model.faces, model.device());
        Ok(BodyContext {
            faces,
            model,
            canonical,
            topology,
            max_edge_length,
            canonical_bvh,
            pool: SpatialPool::default(),
        })
    }

    pub fn device(&self) -> Device {
        self.model.device()
    }

    /// The context with the model's tensors on `device`.
    pub fn to_device(self, device: Device) -> Self {
        let model = self.model.to(device, Kind::Float);
        let canonical = CanonicalBody::new(&model);
        BodyContext {
            faces: self.faces.to_device(device),
            model,
            canonical,
            ..self
        }
    }
}

fn faces_tensor(faces: &[[u32; 3]], device: Device) -> Tensor {
    let flat: Vec<i64> = faces.iter().flatten().map(|&i| i64::from(i)).collect();
    Tensor::from_slice(&flat).view([-1, 3]).to_device(device)
}

/// One batch of posed bodies.
pub struct PosedBodies {
    pub output: BodyOutput,
    /// Rest-space offsets from each body's rest shape to the canonical rest shape, (B, V, 3).
    pub rest_offsets: Tensor,
    pub vertices: Vec<Vec<Vec3>>,
    pub trees: Vec<KdTree>,
    pub bvhs: Vec<Bvh>,
    /// Axis-aligned bounds of each posed body.
    pub bounds: Vec<(Vec3, Vec3)>,
    /// The context's triangles (F, 3) (a handle, not a copy).
    pub faces: Tensor,
    /// The posed meshes the BVHs were built from, kept for the pool.
    meshes: Vec<TriMesh>,
    pool: SpatialPool,
    /// The device backend's geometry, when it was built ahead of the render.
    device_bodies: Option<PreparedDeviceBodies>,
}

/// [`DeviceBody`]s of every body of a batch and the settings they were built for: a
/// render with other settings builds its own.
#[derive(Debug)]
struct PreparedDeviceBodies {
    margin: f32,
    spec: GridSpec,
    device: Device,
    bodies: Vec<DeviceBody>,
}

impl Drop for PosedBodies {
    /// Hands the spatial structures back for the next batch to rebuild.
    fn drop(&mut self) {
        let Ok(mut free) = self.pool.lock() else {
            return;
        };
        let spatial = self
            .trees
            .drain(..)
            .zip(self.bvhs.drain(..))
            .zip(self.meshes.drain(..))
            .map(|((tree, bvh), mesh)| BodySpatial { tree, bvh, mesh });
        for entry in spatial {
            if free.len() >= POOL_LIMIT {
                break;
            }
            free.push(entry);
        }
    }
}

/// What posing needs of a [`BodyContext`], in tensors of its own, so that a thread other
/// than the context's can pose bodies (the training loop poses the next batch's while the
/// current step runs; tensors are `Send` but not `Sync`). The structures it builds go
/// back to the context's pool.
#[derive(Debug)]
pub struct Poser {
    model: BodyModel,
    canonical: CanonicalBody,
    topology: Arc<MeshTopology>,
    pool: SpatialPool,
    faces: Tensor,
}

impl BodyContext {
    /// A [`Poser`] with copies of this context's tensors: it poses bit for bit as the
    /// context does (the same values through the same operations).
    pub fn poser(&self) -> Poser {
        Poser {
            model: self.model.deep_copy(),
            canonical: self.canonical.deep_copy(),
            topology: self.topology.clone(),
            pool: self.pool.clone(),
            faces: self.faces.copy(),
        }
    }
}

impl Poser {
    /// As [`PosedBodies::new`] with the context this poser came from.
    pub fn pose(&self, body_vectors: &Tensor) -> Result<PosedBodies> {
        PosedBodies::pose(
            &self.model,
            &self.canonical,
            &self.topology,
            &self.pool,
            &self.faces,
            body_vectors,
        )
    }

    pub fn model(&self) -> &BodyModel {
        &self.model
    }
}

impl PosedBodies {
    /// Poses the bodies of (B, 86) body vectors (the label layout).
    pub fn new(context: &BodyContext, body_vectors: &Tensor) -> Result<Self> {
        Self::pose(
            &context.model,
            &context.canonical,
            &context.topology,
            &context.pool,
            &context.faces,
            body_vectors,
        )
    }

    fn pose(
        model: &BodyModel,
        canonical: &CanonicalBody,
        topology: &Arc<MeshTopology>,
        pool: &SpatialPool,
        face_indices: &Tensor,
        body_vectors: &Tensor,
    ) -> Result<Self> {
        let params = BodyParams::from_vectors(&body_vectors.to_kind(Kind::Float));
        let output = model.forward(&params);
        let rest_offsets = canonical.rest_offsets(&output);
        let batch = output.vertices.size()[0];
        let vertices: Vec<Vec<Vec3>> = (0..batch)
            .map(|b| tensor_to_points(&output.vertices.get(b)))
            .collect();
        // Tensors are not Sync: hand the threads only plain data.
        let faces = &model.faces;
        let recycled: Vec<Option<BodySpatial>> = {
            let mut free = pool
                .lock()
                .map_err(|_| anyhow::anyhow!("the spatial structure pool was poisoned"))?;
            (0..vertices.len()).map(|_| free.pop()).collect()
        };
        let built: Vec<Result<BodySpatial>> = vertices
            .par_iter()
            .zip(recycled.into_par_iter())
            .map(|(v, slot)| {
                let spatial = match slot {
                    Some(mut s) => {
                        s.mesh.positions.clear();
                        s.mesh.positions.extend_from_slice(v);
                        s.tree.rebuild(v)?;
                        s.bvh.rebuild(&s.mesh)?;
                        s
                    }
                    None => {
                        let mesh = TriMesh::new(v.clone(), faces.clone())?;
                        BodySpatial {
                            tree: KdTree::build(v)?,
                            bvh: Bvh::build_with_topology(&mesh, topology.clone())?,
                            mesh,
                        }
                    }
                };
                Ok(spatial)
            })
            .collect();
        let mut trees = Vec::with_capacity(built.len());
        let mut bvhs = Vec::with_capacity(built.len());
        let mut meshes = Vec::with_capacity(built.len());
        for b in built {
            let spatial = b.context("posed body mesh (a NaN in the body label?)")?;
            trees.push(spatial.tree);
            bvhs.push(spatial.bvh);
            meshes.push(spatial.mesh);
        }
        let bounds = vertices.iter().map(|v| vec3::bounds(v)).collect();
        Ok(PosedBodies {
            output,
            rest_offsets,
            vertices,
            trees,
            bvhs,
            bounds,
            faces: face_indices.shallow_clone(),
            meshes,
            pool: pool.clone(),
            device_bodies: None,
        })
    }

    pub fn batch_size(&self) -> usize {
        self.vertices.len()
    }

    /// Builds every body's [`DeviceBody`] now (the signed-distance grids are the costly
    /// part of posing for the device backend), for a render with these settings to take
    /// instead of building them itself.
    pub fn prepare_device_bodies(
        &mut self,
        margin: f32,
        spec: &GridSpec,
        device: Device,
    ) -> Result<()> {
        let bodies = (0..self.batch_size())
            .map(|b| DeviceBody::new(self, b, margin, spec, device))
            .collect::<Result<Vec<_>>>()?;
        self.device_bodies = Some(PreparedDeviceBodies {
            margin,
            spec: *spec,
            device,
            bodies,
        });
        Ok(())
    }

    /// Body `b`'s [`DeviceBody`] when [`Self::prepare_device_bodies`] built it with these
    /// settings.
    pub fn prepared_device_body(
        &self,
        b: usize,
        margin: f32,
        spec: &GridSpec,
        device: Device,
    ) -> Option<&DeviceBody> {
        self.device_bodies
            .as_ref()
            .filter(|p| p.margin == margin && p.spec == *spec && p.device == device)
            .and_then(|p| p.bodies.get(b))
    }

    /// Bounds of body `b` grown by `margin`, as two (3,) tensors.
    pub fn box_tensors(&self, b: usize, margin: f32, device: Device) -> (Tensor, Tensor) {
        let (lo, hi) = self.bounds[b];
        let lo = lo.map(|v| v - margin);
        let hi = hi.map(|v| v + margin);
        (
            Tensor::from_slice(&lo).to_device(device),
            Tensor::from_slice(&hi).to_device(device),
        )
    }
}
