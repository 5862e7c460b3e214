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
use nalgebra::{
    IsometryMatrix3, Matrix3, Matrix4, Point3, Rotation3, Translation3, UnitQuaternion, Vector3,
};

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

    /// Maps world points (mm) into the OpenCV camera frame. A rotation matrix, not a
    /// quaternion: the rendered frames stay bit for bit those of the matrix it was built from.
    pub fn camera_from_world(&self) -> IsometryMatrix3<f32> {
        let t = self.pitch_deg.to_radians();
        let forward = Vector3::new(0.0, -t.sin(), -t.cos());
        let right = Vector3::x();
        let down = forward.cross(&right);
        let world_from_camera = Matrix3::from_columns(&[right, down, forward]);
        let r = world_from_camera.transpose();
        let eye = Vector3::new(0.0, self.height_mm, self.distance_mm);
        IsometryMatrix3::from_parts(
            Translation3::from(-r * eye),
            Rotation3::from_matrix_unchecked(r),
        )
    }
}

/// A pose given in the world frame, expressed in the camera frame (what `PoseMap` and the
/// renderer take).
pub fn pose_in_camera(camera_from_world: &IsometryMatrix3<f32>, world: &Pose) -> Pose {
    let q = UnitQuaternion::from_rotation_matrix(&camera_from_world.rotation);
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

/// A coloured box of the furniture, world mm (centre, full size).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prop {
    pub centre_mm: Point3<f32>,
    pub size_mm: Vector3<f32>,
    pub rgb: [f32; 3],
}

#[derive(Debug, Clone, PartialEq)]
pub struct Room {
    /// Distance of the back wall behind the person (mm, along -Z).
    pub wall_behind_mm: f32,
    pub occluder: Option<Occluder>,
    /// Furniture beside the person (`Room::furniture`), empty for a bare room.
    pub props: Vec<Prop>,
}

impl Default for Room {
    fn default() -> Self {
        Room {
            wall_behind_mm: 1500.0,
            occluder: None,
            props: Vec::new(),
        }
    }
}

impl Room {
    /// This room with `Room::furniture` in it when `furnished` (else as it is).
    pub fn furnished(mut self, furnished: bool) -> Room {
        if furnished {
            self.props = Room::furniture(self.wall_behind_mm);
        }
        self
    }

    /// A table to the person's left, a chair to the right and a shelf against the back wall:
    /// surfaces at the person's depth and beside the person, which a tracker must tell from
    /// the body (the person stands at the origin facing +Z, the camera on +Z).
    pub fn furniture(wall_behind_mm: f32) -> Vec<Prop> {
        let b = |x: f32, y: f32, z: f32, w: f32, h: f32, d: f32, rgb: [f32; 3]| Prop {
            centre_mm: Point3::new(x, y, z),
            size_mm: Vector3::new(w, h, d),
            rgb,
        };
        let wood = [0.55, 0.38, 0.22];
        let mut props = vec![b(1250.0, 735.0, -150.0, 1200.0, 30.0, 700.0, wood)];
        for (dx, dz) in [
            (-560.0, -310.0),
            (560.0, -310.0),
            (-560.0, 310.0),
            (560.0, 310.0),
        ] {
            props.push(b(1250.0 + dx, 360.0, -150.0 + dz, 50.0, 720.0, 50.0, wood));
        }
        let fabric = [0.25, 0.30, 0.45];
        props.push(b(-1150.0, 450.0, 250.0, 450.0, 60.0, 450.0, fabric));
        props.push(b(-1150.0, 720.0, 40.0, 450.0, 480.0, 40.0, fabric));
        for (dx, dz) in [
            (-200.0, -200.0),
            (200.0, -200.0),
            (-200.0, 200.0),
            (200.0, 200.0),
        ] {
            props.push(b(
                -1150.0 + dx,
                210.0,
                250.0 + dz,
                35.0,
                420.0,
                35.0,
                fabric,
            ));
        }
        props.push(b(
            -1500.0,
            900.0,
            -wall_behind_mm + 180.0,
            900.0,
            1800.0,
            350.0,
            [0.70, 0.68, 0.60],
        ));
        props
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
        let boxes = self
            .occluder
            .map(|o| Prop {
                centre_mm: Point3::new(o.centre_x_mm, o.size_mm.y / 2.0, o.centre_z_mm),
                size_mm: o.size_mm,
                rgb: [0.60, 0.35, 0.20],
            })
            .into_iter()
            .chain(self.props.iter().copied());
        for o in boxes {
            let mut b = Mesh::cuboid(o.centre_mm, o.size_mm);
            b.colors = Some(vec![o.rgb; 8]);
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
    pub camera_from_world: IsometryMatrix3<f32>,
    view: View,
    room_cam: Mesh,
    model: Model,
    map: PoseMap,
    color_camera: Option<ColorCamera>,
}

/// A colour camera of its own beside the depth camera (an unregistered sensor).
struct ColorCamera {
    calibration: Calibration,
    view: View,
    color_from_depth: Matrix4<f32>,
}

/// The unregistered sensor `avatar synth seq --unregistered` films through: our own model of a
/// RealSense- or Azure-Kinect-like colour camera (16:9 HD, a wider lens than the depth camera's
/// with mild barrel distortion, 30 mm to the depth camera's right and turned by half a degree).
/// Depth stays the reference camera.
pub fn unregistered_color_camera() -> Calibration {
    let mut c = Calibration::new(crate::geom::Intrinsics {
        width: 1280,
        height: 720,
        fx: 905.0,
        fy: 905.0,
        cx: 641.5,
        cy: 362.2,
    });
    c.distortion = [-0.09, 0.03, 0.0005, -0.0003, 0.0];
    let r = crate::geom::transform::rotation_from_rodrigues(nalgebra::Vector3::new(
        0.004, -0.008, 0.002,
    ));
    c.camera_from_world = Some(crate::geom::transform::from_rotation_translation(
        &r,
        &nalgebra::Vector3::new(-30.0, 0.4, -0.8),
    ));
    c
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
    color_positions: Vec<Point3<f32>>,
    color_normals: Vec<Vector3<f32>>,
    color_tile: RgbdTile,
}

/// One rendered frame: what a perfect sensor sees, and where the body's joints are.
pub struct Shot {
    /// In the colour camera's image (the depth camera's for a registered sensor).
    pub color: RgbImage,
    pub depth: DepthFrame,
    /// An unregistered sensor's colour camera's depth, undistorted (what hides a joint there).
    pub color_depth: Option<DepthFrame>,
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
            color_camera: None,
        })
    }

    /// Films colour through its own camera: `color` maps depth-camera points into it
    /// (`camera_from_world`) and has its own intrinsics and lens distortion.
    pub fn with_color_camera(mut self, color: Calibration) -> Result<Self> {
        let m = color.camera_from_world.unwrap_or_else(Matrix4::identity);
        let view = View::full(&color)?;
        self.color_camera = Some(ColorCamera {
            view,
            color_from_depth: m.cast::<f32>(),
            calibration: color,
        });
        Ok(self)
    }

    /// The colour camera's calibration when it is its own.
    pub fn color_calibration(&self) -> Option<&Calibration> {
        self.color_camera.as_ref().map(|c| &c.calibration)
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
        shade(
            &s.positions,
            &s.triangles,
            &s.colors,
            &mut s.normals,
            &self.view,
            &mut s.tile,
        );
        let (color, color_depth) = match &self.color_camera {
            None => (s.tile.take_color(), None),
            Some(cam) => {
                s.color_positions.clear();
                s.color_positions.extend(
                    s.positions
                        .iter()
                        .map(|p| cam.color_from_depth.transform_point(p)),
                );
                shade(
                    &s.color_positions,
                    &s.triangles,
                    &s.colors,
                    &mut s.color_normals,
                    &cam.view,
                    &mut s.color_tile,
                );
                let pinhole = s.color_tile.take_color();
                let distorted = distort_image(&pinhole, &cam.calibration);
                (distorted, Some(s.color_tile.depth().to_frame()))
            }
        };
        Shot {
            color,
            depth: s.tile.depth().to_frame(),
            color_depth,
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

/// Renders the coloured, headlit scene (camera-frame positions) into `tile`; `normals` is
/// scratch.
fn shade(
    positions: &[Point3<f32>],
    triangles: &[[u32; 3]],
    colors: &[[f32; 3]],
    normals: &mut Vec<Vector3<f32>>,
    view: &View,
    tile: &mut RgbdTile,
) {
    vertex_normals(positions, triangles, normals);
    let material = Material {
        colors: Some(colors),
        normals: Some(normals),
        light: Headlight::default(),
        ..Material::default()
    };
    render_rgbd(positions, triangles, &material, view, tile);
}

/// What the lens makes of a pinhole image: each output pixel reads the pinhole image where its
/// undistorted ray points (bilinear), as a real camera's distorted picture of the scene.
pub fn distort_image(pinhole: &RgbImage, calibration: &Calibration) -> RgbImage {
    let k = calibration.intrinsics;
    let (w, h) = (pinhole.width(), pinhole.height());
    let mut out = RgbImage::new(w, h);
    for v in 0..h {
        for u in 0..w {
            let xd = (u as f64 - k.cx) / k.fx;
            let yd = (v as f64 - k.cy) / k.fy;
            let (x, y) = crate::geom::registration::undistort(xd, yd, &calibration.distortion);
            let (px, py) = (k.fx * x + k.cx, k.fy * y + k.cy);
            let (x0, y0) = (px.floor(), py.floor());
            let (fx, fy) = ((px - x0) as f32, (py - y0) as f32);
            let mut acc = [0f32; 3];
            for (dy, wy) in [(0.0, 1.0 - fy), (1.0, fy)] {
                for (dx, wx) in [(0.0, 1.0 - fx), (1.0, fx)] {
                    let (xx, yy) = (
                        (x0 + dx).clamp(0.0, w as f64 - 1.0) as u32,
                        (y0 + dy).clamp(0.0, h as f64 - 1.0) as u32,
                    );
                    let p = pinhole.get_pixel(xx, yy).0;
                    for c in 0..3 {
                        acc[c] += wx * wy * p[c] as f32;
                    }
                }
            }
            out.put_pixel(
                u,
                v,
                image::Rgb(acc.map(|a| a.round().clamp(0.0, 255.0) as u8)),
            );
        }
    }
    out
}
