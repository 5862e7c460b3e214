//! The built-in bodies: named sizes, closed surfaces, distinct silhouettes, working rigs.

use avatar::body::Model;
use avatar::body::builtin::Preset;
use avatar::body::human::{Pose, PoseMap};
use avatar::body::pose::ANGLE_NAMES;
use avatar::body::skinning::{Blend, Skinner};
use nalgebra::{Matrix4, Point3, UnitQuaternion, Vector3};
use std::sync::OnceLock;

fn body(p: Preset) -> &'static Model {
    static CACHE: [OnceLock<Model>; 4] = [const { OnceLock::new() }; 4];
    let i = Preset::ALL.iter().position(|q| *q == p).unwrap();
    CACHE[i].get_or_init(|| avatar::models::by_name(p.name()).unwrap())
}

fn components(m: &Model) -> usize {
    let n = m.mesh.vertex_count();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(p: &mut [usize], mut i: usize) -> usize {
        while p[i] != i {
            p[i] = p[p[i]];
            i = p[i];
        }
        i
    }
    for t in &m.mesh.triangles {
        for k in 0..2 {
            let (a, b) = (
                find(&mut parent, t[k] as usize),
                find(&mut parent, t[k + 1] as usize),
            );
            parent[a] = b;
        }
    }
    (0..n).filter(|&i| find(&mut parent, i) == i).count()
}

#[test]
fn presets_have_their_named_height_and_a_plausible_mass() {
    for p in Preset::ALL {
        let m = body(p);
        let b = m.mesh.bounds().unwrap();
        let (h_m, kg) = p.height_mass();
        assert!(
            (b.max.y - b.min.y - h_m * 1000.0).abs() < 10.0,
            "{}: height {}",
            p.name(),
            b.max.y - b.min.y
        );
        assert!(b.min.y.abs() < 2.0, "{}: soles at {}", p.name(), b.min.y);
        // Body density is about 1.01 kg/L: the volume should carry the named mass within 10%.
        let mass = m.mesh.signed_volume() / 1e6 * 1.01;
        assert!(
            (mass as f32 / kg - 1.0).abs() < 0.10,
            "{}: {mass:.1} kg from volume vs {kg}",
            p.name()
        );
    }
}

#[test]
fn presets_are_closed_manifold_single_surfaces_of_5k_to_20k_triangles() {
    for p in Preset::ALL {
        let m = body(p);
        let t = m.mesh.topology();
        assert!(t.is_watertight_manifold(), "{}: {t:?}", p.name());
        assert!(m.mesh.signed_volume() > 0.0, "outward");
        assert_eq!(components(m), 1, "{}", p.name());
        let n = m.mesh.triangle_count();
        assert!((5_000..=20_000).contains(&n), "{}: {n} triangles", p.name());
        m.validate().unwrap();
        assert!(m.rig.as_ref().unwrap().skin.max_sum_error() < 1e-5);
    }
}

#[test]
fn hands_and_feet_are_weighted_to_their_own_joints() {
    let m = body(Preset::M1);
    let rig = m.rig.as_ref().unwrap();
    let sk = &rig.skeleton;
    let rest = sk.rest_positions();
    let dominant = |v: usize| rig.skin.joints[v][0] as usize;
    let (lw, la, head) = (
        sk.find("l_wrist").unwrap(),
        sk.find("l_ankle").unwrap(),
        sk.find("head").unwrap(),
    );
    let mut checked = 0;
    for (v, p) in m.mesh.positions.iter().enumerate() {
        if p.x > rest[lw].x + 60.0 {
            assert_eq!(
                sk.joints()[dominant(v)].name,
                "l_wrist",
                "hand vertex {v} at {p}"
            );
            checked += 1;
        }
        if p.y < rest[la].y - 20.0 && p.x > 0.0 && p.z < rest[la].z + 50.0 {
            assert_eq!(
                sk.joints()[dominant(v)].name,
                "l_ankle",
                "heel vertex {v} at {p}"
            );
            checked += 1;
        }
        if p.y > rest[head].y + 80.0 {
            assert_eq!(dominant(v), head, "skull vertex {v}");
            checked += 1;
        }
    }
    assert!(checked > 100, "{checked}");
}

/// Front-view silhouette (orthographic, 5 mm pixels) of a body scaled to 1700 mm.
fn front_mask(m: &Model) -> Vec<bool> {
    let b = m.mesh.bounds().unwrap();
    let s = 1700.0 / (b.max.y - b.min.y);
    let (w, h) = (420usize, 360usize);
    let px = |p: &Point3<f32>| {
        (
            (p.x * s) / 5.0 + w as f32 / 2.0,
            h as f32 - (p.y - b.min.y) * s / 5.0,
        )
    };
    let mut mask = vec![false; w * h];
    for t in &m.mesh.triangles {
        let [a, b2, c] = t.map(|i| px(&m.mesh.positions[i as usize]));
        let area = (b2.0 - a.0) * (c.1 - a.1) - (b2.1 - a.1) * (c.0 - a.0);
        if area.abs() < 1e-9 {
            continue;
        }
        let (x0, x1) = (
            a.0.min(b2.0).min(c.0).floor().max(0.0) as usize,
            a.0.max(b2.0).max(c.0).ceil().min(w as f32 - 1.0) as usize,
        );
        let (y0, y1) = (
            a.1.min(b2.1).min(c.1).floor().max(0.0) as usize,
            a.1.max(b2.1).max(c.1).ceil().min(h as f32 - 1.0) as usize,
        );
        for y in y0..=y1 {
            for x in x0..=x1 {
                let (qx, qy) = (x as f32 + 0.5, y as f32 + 0.5);
                let w0 = ((b2.0 - qx) * (c.1 - qy) - (b2.1 - qy) * (c.0 - qx)) / area;
                let w1 = ((c.0 - qx) * (a.1 - qy) - (c.1 - qy) * (a.0 - qx)) / area;
                if w0 >= 0.0 && w1 >= 0.0 && w0 + w1 <= 1.0 {
                    mask[y * w + x] = true;
                }
            }
        }
    }
    mask
}

#[test]
fn the_four_silhouettes_differ_at_equal_height() {
    let masks: Vec<Vec<bool>> = Preset::ALL.iter().map(|p| front_mask(body(*p))).collect();
    for i in 0..4 {
        for j in i + 1..4 {
            let inter = masks[i]
                .iter()
                .zip(&masks[j])
                .filter(|(a, b)| **a && **b)
                .count();
            let union = masks[i]
                .iter()
                .zip(&masks[j])
                .filter(|(a, b)| **a || **b)
                .count();
            let iou = inter as f32 / union as f32;
            eprintln!(
                "IoU {} vs {}: {iou:.3}",
                Preset::ALL[i].name(),
                Preset::ALL[j].name()
            );
            assert!(
                iou < 0.9,
                "{} vs {}: IoU {iou}",
                Preset::ALL[i].name(),
                Preset::ALL[j].name()
            );
        }
    }
}

fn bent_pose(pelvis: Vector3<f32>) -> Pose {
    let mut p = Pose::rest(
        pelvis,
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.3),
    );
    let a = |n: &str| ANGLE_NAMES.iter().position(|x| *x == n).unwrap();
    p.angles[a("l_elbow_yaw")] = -1.4;
    p.angles[a("r_shoulder_pitch")] = 1.2;
    p.angles[a("r_shoulder_roll")] = 0.8;
    p.angles[a("l_knee_pitch")] = -1.2;
    p.angles[a("l_hip_pitch")] = 0.8;
    p.angles[a("spine_yaw")] = 0.4;
    p.angles[a("neck_pitch")] = 0.2;
    p
}

/// The `.glb` export, read back by the gltf crate and skinned from the file's own nodes, inverse
/// bind matrices, joints and weights, matches our own skinning of the same pose.
#[test]
fn glb_export_poses_correctly_in_the_gltf_crate() {
    let m = body(Preset::F2);
    let rig = m.rig.as_ref().unwrap();
    let bytes = avatar::io::glb::to_bytes(m).unwrap();
    let (doc, buffers, _) = gltf::import_slice(&bytes).unwrap();
    let skin = doc.skins().next().unwrap();
    let mesh = doc.meshes().next().unwrap();
    let prim = mesh.primitives().next().unwrap();
    let reader = prim.reader(|b| Some(&buffers[b.index()]));
    let positions: Vec<[f32; 3]> = reader.read_positions().unwrap().collect();
    let joints: Vec<[u16; 4]> = reader.read_joints(0).unwrap().into_u16().collect();
    let weights: Vec<[f32; 4]> = reader.read_weights(0).unwrap().into_f32().collect();
    let ibms: Vec<[[f32; 4]; 4]> = skin
        .reader(|b| Some(&buffers[b.index()]))
        .read_inverse_bind_matrices()
        .unwrap()
        .collect();
    let joint_nodes: Vec<usize> = skin.joints().map(|n| n.index()).collect();

    // Pose the file's nodes: each joint's local rotation is the pose's rotation for the joint of
    // the same name, applied after its rest transform (metres in the file).
    let sk = &rig.skeleton;
    let map = PoseMap::new(sk).unwrap();
    let pelvis = sk.rest_positions()[map.root()].coords;
    let pose = bent_pose(pelvis);
    let mut ours_g = Vec::new();
    map.globals_into(sk, &pose, &mut ours_g);
    let nodes: Vec<gltf::Node> = doc.nodes().collect();
    let mut parent = vec![None; nodes.len()];
    for n in &nodes {
        for c in n.children() {
            parent[c.index()] = Some(n.index());
        }
    }
    let mut world: Vec<Option<Matrix4<f32>>> = vec![None; nodes.len()];
    fn global(
        i: usize,
        parent: &[Option<usize>],
        local: &dyn Fn(usize) -> Matrix4<f32>,
        memo: &mut Vec<Option<Matrix4<f32>>>,
    ) -> Matrix4<f32> {
        if let Some(m) = memo[i] {
            return m;
        }
        let l = local(i);
        let g = match parent[i] {
            Some(p) => global(p, parent, local, memo) * l,
            None => l,
        };
        memo[i] = Some(g);
        g
    }
    let local = |i: usize| -> Matrix4<f32> {
        let n = &nodes[i];
        let rest = Matrix4::from(n.transform().matrix());
        let name = n.name().unwrap_or("");
        let Some(j) = sk.find(name) else { return rest };
        // Our posed local = rest_local * R; recover R from our own globals.
        let pj = sk.joints()[j].parent;
        let ours_local = match pj {
            Some(p) => ours_g[p].try_inverse().unwrap() * ours_g[j],
            None => ours_g[j],
        };
        let r = sk.joints()[j].rest_local.try_inverse().unwrap() * ours_local;
        let mut r_m = r;
        // Translations in the file are metres.
        r_m[(0, 3)] /= 1000.0;
        r_m[(1, 3)] /= 1000.0;
        r_m[(2, 3)] /= 1000.0;
        rest * r_m
    };
    let mut skin_m = Vec::new();
    for (k, &node) in joint_nodes.iter().enumerate() {
        let g = global(node, &parent, &local, &mut world);
        skin_m.push(g * Matrix4::from(ibms[k]));
    }
    let theirs: Vec<Point3<f32>> = positions
        .iter()
        .zip(joints.iter().zip(&weights))
        .map(|(p, (j, w))| {
            let mut acc = Matrix4::zeros();
            for k in 0..4 {
                acc += skin_m[j[k] as usize] * w[k];
            }
            acc.transform_point(&Point3::new(p[0], p[1], p[2])) * 1000.0
        })
        .collect();
    let mut ours = Vec::new();
    Skinner::new().skin(rig, &m.mesh.positions, &ours_g, Blend::Linear, &mut ours);
    let worst = ours
        .iter()
        .zip(&theirs)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f32::max);
    assert!(worst < 0.5, "glb skinned differently by up to {worst} mm");
    // And the pose really moved things (the test would be empty otherwise).
    let moved = ours
        .iter()
        .zip(&m.mesh.positions)
        .map(|(a, b)| (a - b).norm())
        .fold(0.0, f32::max);
    assert!(moved > 300.0, "{moved}");
}
