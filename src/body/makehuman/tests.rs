use super::*;

#[test]
fn spec_parsing() {
    assert_eq!(parse_spec("").unwrap(), Sliders::NEUTRAL);
    assert_eq!(parse_spec("default").unwrap(), Sliders::NEUTRAL);
    let s = parse_spec("male, weight=0.8").unwrap();
    assert_eq!((s.gender, s.weight, s.age), (1.0, 0.8, 0.5));
    let e = parse_spec("girth=1").unwrap_err().to_string();
    assert!(e.contains("\"girth\""), "{e}");
    let e = parse_spec("age=1.5").unwrap_err().to_string();
    assert!(e.contains("outside 0..1"), "{e}");
    let e = parse_spec("age=x").unwrap_err().to_string();
    assert!(e.contains("not a number"), "{e}");
    let e = parse_spec("age=0.1,age=0.2").unwrap_err().to_string();
    assert!(e.contains("twice"), "{e}");
    let e = parse_spec("giant").unwrap_err().to_string();
    assert!(e.contains("unknown MakeHuman preset"), "{e}");
}

#[test]
fn mpfb_interpolation() {
    let s = MacroSlider {
        parts: vec![
            MacroPart {
                lowest: -0.01,
                highest: 0.49998,
                low: "minweight".into(),
                high: "averageweight".into(),
            },
            MacroPart {
                lowest: 0.49999,
                highest: 1.01,
                low: "averageweight".into(),
                high: "maxweight".into(),
            },
        ],
    };
    let c = slider_components(&s, 0.5);
    assert_eq!(
        c,
        vec![("averageweight".into(), 1.0), ("maxweight".into(), 0.0)]
    );
    let c = slider_components(&s, 0.0);
    assert_eq!(c[0].0, "minweight");
    assert!((c[0].1 - 0.98).abs() < 1e-3, "{c:?}");
}

#[test]
fn arms_go_horizontal() {
    let mut a = [Point3::origin(); 21];
    for (i, p) in a.iter_mut().enumerate() {
        *p = Point3::new(0.0, 1000.0 + i as f32, 0.0);
    }
    a[joint_index("l_shoulder")] = Point3::new(170.0, 1340.0, 0.0);
    a[joint_index("l_elbow")] = Point3::new(310.0, 1170.0, 0.0);
    a[joint_index("l_wrist")] = Point3::new(430.0, 1060.0, 160.0);
    let (_, t) = t_pose_globals(&a);
    let (s, e, w) = (
        t[joint_index("l_shoulder")],
        t[joint_index("l_elbow")],
        t[joint_index("l_wrist")],
    );
    assert!(
        (e.y - s.y).abs() < 1e-3 && (w.y - s.y).abs() < 1e-3,
        "{s} {e} {w}"
    );
    assert!(w.x > e.x && e.x > s.x);
    let upper = (a[joint_index("l_elbow")] - a[joint_index("l_shoulder")]).norm();
    assert!(((e - s).norm() - upper).abs() < 1e-2);
}
