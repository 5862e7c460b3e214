//! A model as the tool passes it between stages: a mesh in the avatar frame (rest pose, mm),
//! optionally rigged.

use super::{Skeleton, SkinWeights};
use crate::mesh::Mesh;
use anyhow::{Context, Result, bail};
use nalgebra::Matrix4;

/// Skeleton, skin weights and inverse bind matrices of a skinned mesh.
#[derive(Debug, Clone, PartialEq)]
pub struct Rig {
    pub skeleton: Skeleton,
    pub skin: SkinWeights,
    /// Mesh space to joint space in the bind pose, one per joint (mm).
    pub inverse_bind: Vec<Matrix4<f32>>,
}

impl Rig {
    /// A rig whose bind pose is the skeleton's rest pose.
    pub fn from_rest(skeleton: Skeleton, skin: SkinWeights) -> Self {
        let inverse_bind = skeleton
            .rest_globals()
            .iter()
            .map(|g| g.try_inverse().unwrap_or_else(Matrix4::identity))
            .collect();
        Rig {
            skeleton,
            skin,
            inverse_bind,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Default)]
pub struct Model {
    pub mesh: Mesh,
    pub rig: Option<Rig>,
}

impl Model {
    pub fn unrigged(mesh: Mesh) -> Self {
        Model { mesh, rig: None }
    }

    /// Checks the mesh and, when rigged, that weights, joints and bind matrices agree with it.
    pub fn validate(&self) -> Result<()> {
        self.mesh.validate().context("mesh")?;
        if let Some(rig) = &self.rig {
            if rig.skeleton.is_empty() {
                bail!("the rig has no joints");
            }
            if rig.inverse_bind.len() != rig.skeleton.len() {
                bail!(
                    "{} inverse bind matrices for {} joints",
                    rig.inverse_bind.len(),
                    rig.skeleton.len()
                );
            }
            if rig
                .inverse_bind
                .iter()
                .any(|m| !m.iter().all(|v| v.is_finite()))
            {
                bail!("an inverse bind matrix is not finite");
            }
            rig.skin
                .validate(self.mesh.vertex_count(), rig.skeleton.len())
                .context("skin weights")?;
        }
        Ok(())
    }
}
