use super::*;

/// A polish turns a view about its subject, 2.5 m out: 3 degrees there is a polish (the
/// camera frame's origin moves 130 mm), a 60 mm step is not, nor is a 6-degree turn.
#[test]
fn a_polish_is_measured_at_the_subject() {
    let centre = Point3::new(0.0, 0.0, 2500.0);
    let about_subject = |deg: f32| {
        let r = Rotation3::from_axis_angle(&Vector3::y_axis(), deg.to_radians());
        let t = centre.coords - r * centre.coords;
        let mut m = r.to_homogeneous();
        m.fixed_view_mut::<3, 1>(0, 3).copy_from(&t);
        m
    };
    assert!(about_subject(3.0).fixed_view::<3, 1>(0, 3).norm() > 100.0);
    assert!(is_polish(&about_subject(3.0), &centre));
    assert!(!is_polish(&about_subject(6.0), &centre));
    let step = Matrix4::new_translation(&Vector3::new(60.0, 0.0, 0.0));
    assert!(!is_polish(&step, &centre));
}

/// A T-posed stick person 1700 mm tall standing on the floor y = 0, 2 m from the camera:
/// a trunk and legs 100 mm either side of its axis, arms along x at 1400 mm out to 800 mm.
fn t_pose_maps() -> fuse::VertexNormalMaps {
    let mut points = Vec::new();
    for h in (0..=1700).step_by(20) {
        for x in [-100.0, 100.0] {
            points.push(Some(Point3::new(x, h as f32, 2000.0)));
        }
    }
    for x in (300..=800).step_by(20) {
        for s in [-1.0, 1.0] {
            points.push(Some(Point3::new(s * x as f32, 1400.0, 2000.0)));
        }
    }
    points.push(None);
    let normals = points.iter().map(|p| p.map(|_| -Vector3::z())).collect();
    (points, normals)
}

#[test]
fn the_pairs_see_the_trunk_without_the_arms() {
    let floor = segment::Plane {
        normal: Vector3::y(),
        offset: 0.0,
    };
    let maps = t_pose_maps();
    let (points, normals) = trunk_only(&maps, &floor);
    for ((before, after), n) in maps.0.iter().zip(&points).zip(&normals) {
        let Some(p) = before else {
            assert!(after.is_none() && n.is_none());
            continue;
        };
        // The arms start 300 mm out, past 0.15 of the height (255 mm) from the axis.
        let arm = p.x.abs() >= 300.0;
        assert_eq!(after.is_none(), arm, "{p}");
        assert_eq!(n.is_none(), arm, "{p}");
    }
    // Without the hips in view there is no axis to measure from: nothing is dropped.
    let high: Vec<Option<Point3<f32>>> =
        maps.0.iter().map(|p| p.filter(|p| p.y > 1100.0)).collect();
    let n = vec![None; high.len()];
    assert_eq!(trunk_only(&(high.clone(), n), &floor).0, high);
}
