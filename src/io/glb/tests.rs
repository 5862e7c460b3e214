use super::*;

#[test]
fn influences_sum_to_one_in_f64() {
    let (j, w) = vertex_influences(&[3, 1, 3, 0], &[0.1, 0.7, 0.3, 0.0]);
    assert_eq!(j, [3, 1, 0, 0]);
    let sum: f64 = w.iter().map(|&x| x as f64).sum();
    assert!((sum - 1.0).abs() < 1e-7, "{sum}");
    assert_eq!(w[2], 0.0);
    let (j, w) = vertex_influences(&[5, 6, 7, 8], &[0.0; 4]);
    assert_eq!((j, w), ([0; 4], [1.0, 0.0, 0.0, 0.0]));
}

#[test]
fn container_errors_are_specific() {
    let e = check_container(b"PK\x03\x04 not a glb at all").unwrap_err();
    assert!(e.to_string().contains("not a GLB"), "{e}");
    let mut h = b"glTF".to_vec();
    h.extend_from_slice(&1u32.to_le_bytes());
    h.extend_from_slice(&20u32.to_le_bytes());
    let e = check_container(&h).unwrap_err();
    assert!(e.to_string().contains("version 1"), "{e}");
}
