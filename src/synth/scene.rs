//! The room the synthetic person stands in: a floor, a wall behind, an optional box in front, and
//! the camera that films it. World frame: the avatar conventions (+Y up, floor at y = 0), the
//! person's pelvis above the origin.

use crate::body::Model;
use crate::body::human::{Pose, PoseMap};
use crate::body::skinning::{Blend, Skinner};
use crate::geom::Calibration;
use crate::io::depth::DepthFrame;
use crate::mesh::Mesh;
use crate::render::{Headlight, Material, RgbdTile, View, render_rgbd, vertex_normals};
use anyhow::Result;
use image::RgbImage;
use nalgebra::{Matrix3, Matrix4, Point3, Rotation3, UnitQuaternion, Vector3};

/// Where the camera stands: on the +Z side of the person, looking back at them (towards -Z),
/// tilted down by `pitch_deg`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CameraPlacement {
    pub height_mm: f32,
    /// Horizontal distance from the camera to the person's vertical axis.
    pub distance_mm: f32,
    pub pitch_deg: f32,
}

impl CameraPlacement {
    /// A camera at `height_mm` and `distance_mm` whose optical axis passes through the person's
    /// vertical axis at height `aim_mm`.
    pub fn aimed(height_mm: f32, distance_mm: f32, aim_mm: f32) -> Self {
        CameraPlacement {
            height_mm,
            distance_mm,
            pitch_deg: ((height_mm - aim_mm) / distance_mm).atan().to_degrees(),
        }
    }

    /// Maps world points (mm) into the OpenCV camera frame.
    pub fn camera_from_world(&self) -> Matrix4<f32> {
        let t = self.pitch_deg.to_radians();
        let forward = Vector3::new(0.0, -t.sin(), -t.cos());
        let right = Vector3::x();
        let down = forward.cross(&right);
        let world_from_camera = Matrix3::from_columns(&[right, down, forward]);
        let r = world_from_camera.transpose();
        let eye = Vector3::new(0.0, self.height_mm, self.distance_mm);
        let mut m = Matrix4::identity();
        m.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&(-r * eye));
        m
    }
}

/// A pose given in the world frame, expressed in the camera frame (what `PoseMap` and the
/// renderer take).
pub fn pose_in_camera(camera_from_world: &Matrix4<f32>, world: &Pose) -> Pose {
    let r: Matrix3<f32> = camera_from_world.fixed_view::<3, 3>(0, 0).into_owned();
    let q = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    Pose {
        root_mm: camera_from_world
            .transform_point(&Point3::from(world.root_mm))
            .coords,
        orientation: q * world.orientation,
        angles: world.angles,
    }
}

/// An axis-aligned box standing on the floor (an occluder), world mm.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Occluder {
    pub centre_x_mm: f32,
    pub centre_z_mm: f32,
    pub size_mm: Vector3<f32>,
}

#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// Distance of the back wall behind the person (mm, along -Z).
    pub wall_behind_mm: f32,
    pub occluder: Option<Occluder>,
}

impl Default for Room {
    fn default() -> Self {
        Room {
            wall_behind_mm: 1500.0,
            occluder: None,
        }
    }
}

/// A grid of quads in the plane `origin + s * u + t * v`, s, t in 0..1, with one colour.
fn quad_grid(
    origin: Point3<f32>,
    u: Vector3<f32>,
    v: Vector3<f32>,
    n: u32,
    rgb: [f32; 3],
    m: &mut Mesh,
) {
    let base = m.positions.len() as u32;
    for j in 0..=n {
        for i in 0..=n {
            m.positions
                .push(origin + u * (i as f32 / n as f32) + v * (j as f32 / n as f32));
        }
    }
    let colours = m.colors.get_or_insert_with(Vec::new);
    colours.resize(m.positions.len(), rgb);
    for j in 0..n {
        for i in 0..n {
            let a = base + j * (n + 1) + i;
            let (b, c, d) = (a + 1, a + n + 1, a + n + 2);
            m.triangles.push([a, b, d]);
            m.triangles.push([a, d, c]);
        }
    }
}

impl Room {
    /// The room's surfaces in the world frame, coloured. Finely tessellated so that near-plane
    /// clipping and perspective leave no visible artefacts.
    pub fn mesh(&self, camera: &CameraPlacement) -> Mesh {
        let mut m = Mesh::default();
        let back = -self.wall_behind_mm;
        let front = camera.distance_mm + 1000.0;
        let half_w = 4000.0;
        quad_grid(
            Point3::new(-half_w, 0.0, back),
            Vector3::new(2.0 * half_w, 0.0, 0.0),
            Vector3::new(0.0, 0.0, front - back),
            16,
            [0.55, 0.50, 0.45],
            &mut m,
        );
        quad_grid(
            Point3::new(-half_w, 0.0, back),
            Vector3::new(2.0 * half_w, 0.0, 0.0),
            Vector3::new(0.0, 3000.0, 0.0),
            16,
            [0.80, 0.80, 0.76],
            &mut m,
        );
        if let Some(o) = self.occluder {
            let h = o.size_mm / 2.0;
            let c = Point3::new(o.centre_x_mm, h.y, o.centre_z_mm);
            let mut b = Mesh::cuboid(c, o.size_mm);
            b.colors = Some(vec![[0.60, 0.35, 0.20]; 8]);
            let base = m.positions.len() as u32;
            m.positions.extend(b.positions);
            if let Some(cols) = m.colors.as_mut() {
                cols.extend(b.colors.unwrap_or_default());
            }
            m.triangles
                .extend(b.triangles.iter().map(|t| t.map(|i| i + base)));
        }
        m
    }
}

/// Everything needed to film one body in one room: reused across frames.
pub struct Studio {
    pub calibration: Calibration,
    pub camera_from_world: Matrix4<f32>,
    view: View,
    room_cam: Mesh,
    model: Model,
    map: PoseMap,
}

/// Per-thread buffers of a `Studio`.
#[derive(Default)]
pub struct StudioScratch {
    skinner: Skinner,
    globals: Vec<Matrix4<f32>>,
    posed: Vec<Point3<f32>>,
    positions: Vec<Point3<f32>>,
    colors: Vec<[f32; 3]>,
    normals: Vec<Vector3<f32>>,
    triangles: Vec<[u32; 3]>,
    tile: RgbdTile,
}

/// One rendered frame: what a perfect sensor sees, and where the body's joints are.
pub struct Shot {
    pub color: RgbImage,
    pub depth: DepthFrame,
    /// Joint global transforms in the camera frame.
    pub globals: Vec<Matrix4<f32>>,
}

impl Studio {
    pub fn new(
        calibration: Calibration,
        camera: &CameraPlacement,
        room: &Room,
        model: &Model,
    ) -> Result<Self> {
        let Some(rig) = &model.rig else {
            anyhow::bail!("the person's model has no rig");
        };
        let map = PoseMap::new(&rig.skeleton)?;
        let camera_from_world = camera.camera_from_world();
        let mut room_cam = room.mesh(camera);
        for p in &mut room_cam.positions {
            *p = camera_from_world.transform_point(p);
        }
        let view = View::full(&calibration)?;
        Ok(Studio {
            calibration,
            camera_from_world,
            view,
            room_cam,
            model: model.clone(),
            map,
        })
    }

    pub fn model(&self) -> &Model {
        &self.model
    }

    pub fn pose_map(&self) -> &PoseMap {
        &self.map
    }

    /// Renders the person in `world_pose` (world frame) in the room.
    pub fn shoot(&self, world_pose: &Pose, s: &mut StudioScratch) -> Shot {
        let pose = pose_in_camera(&self.camera_from_world, world_pose);
        let rig = self.model.rig.as_ref().expect("checked in new");
        self.map.globals_into(&rig.skeleton, &pose, &mut s.globals);
        s.skinner.skin(
            rig,
            &self.model.mesh.positions,
            &s.globals,
            Blend::DualQuaternion,
            &mut s.posed,
        );
        let body = &self.model.mesh;
        s.positions.clear();
        s.positions.extend_from_slice(&s.posed);
        s.positions.extend_from_slice(&self.room_cam.positions);
        s.colors.clear();
        match &body.colors {
            Some(c) => s.colors.extend_from_slice(c),
            None => s.colors.resize(body.vertex_count(), [0.8, 0.7, 0.6]),
        }
        s.colors.extend(self.room_cam.colors.iter().flatten());
        let nb = body.vertex_count() as u32;
        s.triangles.clear();
        s.triangles.extend_from_slice(&body.triangles);
        s.triangles
            .extend(self.room_cam.triangles.iter().map(|t| t.map(|i| i + nb)));
        vertex_normals(&s.positions, &s.triangles, &mut s.normals);
        let material = Material {
            colors: Some(&s.colors),
            normals: Some(&s.normals),
            light: Headlight::default(),
            ..Material::default()
        };
        render_rgbd(
            &s.positions,
            &s.triangles,
            &material,
            &self.view,
            &mut s.tile,
        );
        Shot {
            color: s.tile.take_color(),
            depth: s.tile.depth().to_frame(),
            globals: s.globals.clone(),
        }
    }

    /// The rest-pose mesh placed by `world_pose`, in the camera frame (ground truth surfaces).
    pub fn posed_mesh(&self, world_pose: &Pose) -> Mesh {
        let pose = pose_in_camera(&self.camera_from_world, world_pose);
        let rig = self.model.rig.as_ref().expect("checked in new");
        let mut globals = Vec::new();
        self.map.globals_into(&rig.skeleton, &pose, &mut globals);
        let mut posed = Vec::new();
        Skinner::new().skin(
            rig,
            &self.model.mesh.positions,
            &globals,
            Blend::DualQuaternion,
            &mut posed,
        );
        let mut m = self.model.mesh.clone();
        m.positions = posed;
        m.compute_normals();
        m
    }
}
