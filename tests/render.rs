//! The CPU renderer (`docs/render.md`): analytic depth, coverage rules, clipping, the zoomed
//! projection, and the batch API against single renders.

mod common;

use avatar::body::Model;
use avatar::body::human::{Pose, PoseMap};
use avatar::body::pose::ANGLE_LIMITS;
use avatar::body::skinning::{Blend, Skinner};
use avatar::geom::camera::{Calibration, Intrinsics};
use avatar::render::{
    self, BatchRenderer, DepthTile, Headlight, Material, RgbdTile, Scratch, View, Viewport,
};
use common::shapes::icosphere;
use nalgebra::{Point3, Rotation3, UnitQuaternion, Vector3};
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::f64::consts::PI;
use std::sync::OnceLock;
use std::sync::atomic::{AtomicUsize, Ordering};

/// Counts heap allocations made on threads that opted in (so other tests running in parallel do
/// not disturb the count).
struct Counting;

static ALLOCATIONS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    static TRACKED: Cell<bool> = const { Cell::new(false) };
}

fn note_allocation() {
    if TRACKED.try_with(Cell::get).unwrap_or(false) {
        ALLOCATIONS.fetch_add(1, Ordering::Relaxed);
    }
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note_allocation();
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note_allocation();
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Allocations `f` makes on this thread.
fn allocations_of(f: impl FnOnce()) -> usize {
    TRACKED.with(|t| t.set(true));
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    f();
    let after = ALLOCATIONS.load(Ordering::SeqCst);
    TRACKED.with(|t| t.set(false));
    after - before
}

/// An off-centre principal point, so that nothing lines up by accident.
const K: Intrinsics = Intrinsics {
    width: 640,
    height: 480,
    fx: 575.816,
    fy: 575.816,
    cx: 319.37,
    cy: 241.61,
};

fn full_view() -> View {
    View::new(&K, Viewport::full(&K), 640, 480, 100.0, 10_000.0).unwrap()
}

fn m1() -> &'static Model {
    static M1: OnceLock<Model> = OnceLock::new();
    M1.get_or_init(|| avatar::models::by_name("M1").unwrap())
}

/// The ray through full-image pixel-centre coordinates (u, v), scaled to z = 1.
fn ray(k: &Intrinsics, u: f64, v: f64) -> Vector3<f64> {
    Vector3::new((u - k.cx) / k.fx, (v - k.cy) / k.fy, 1.0)
}

/// Depth along +Z where the ray through (u, v) meets the plane through `a` with normal `n`.
fn plane_depth(k: &Intrinsics, u: f64, v: f64, a: &Vector3<f64>, n: &Vector3<f64>) -> f64 {
    let d = ray(k, u, v);
    n.dot(a) / n.dot(&d)
}

/// Signed distance in image pixels from (u, v) to the image line of the plane through the
/// camera centre with normal `n`; positive on the side `n` points to.
fn line_distance(k: &Intrinsics, u: f64, v: f64, n: &Vector3<f64>) -> f64 {
    let f = n.dot(&ray(k, u, v));
    f / ((n.x / k.fx).powi(2) + (n.y / k.fy).powi(2)).sqrt()
}

/// Signed distance in pixels from (u, v) to the outline of what a camera sees of the convex
/// polygon `corners` (camera frame) in front of the near plane: positive inside. Exact at the
/// boundary, conservative away from it; the polygon may reach behind the camera.
fn polygon_margin(k: &Intrinsics, u: f64, v: f64, corners: &[Vector3<f64>], near: f64) -> f64 {
    let n_poly = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
    let centroid = corners.iter().sum::<Vector3<f64>>() / corners.len() as f64;
    let mut m = f64::INFINITY;
    for i in 0..corners.len() {
        let (a, b) = (corners[i], corners[(i + 1) % corners.len()]);
        let mut n = a.cross(&b);
        if n.dot(&centroid) < 0.0 {
            n = -n;
        }
        m = m.min(line_distance(k, u, v, &n));
    }
    // The near line: the polygon's plane at z = near. Visible where the hit depth >= near.
    let mut np = n_poly;
    if np.dot(&corners[0]) < 0.0 {
        np = -np;
    }
    let c = np.dot(&corners[0]) / near;
    let g = c - np.dot(&ray(k, u, v));
    let grad = ((np.x / k.fx).powi(2) + (np.y / k.fy).powi(2)).sqrt();
    if grad > 0.0 {
        m = m.min(g / grad);
    } else if g < 0.0 {
        m = m.min(-1e9);
    }
    m
}

fn quad(centre: Vector3<f64>, half_w: f64, half_h: f64, rot: Rotation3<f64>) -> Vec<Vector3<f64>> {
    [(-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0)]
        .iter()
        .map(|&(x, y)| centre + rot * Vector3::new(x * half_w, y * half_h, 0.0))
        .collect()
}

fn to_f32(ps: &[Vector3<f64>]) -> Vec<Point3<f32>> {
    ps.iter()
        .map(|p| Point3::new(p.x as f32, p.y as f32, p.z as f32))
        .collect()
}

/// Largest gap between the sphere and a face plane of the tessellation, mm.
fn sagitta(ps: &[Vector3<f64>], tris: &[[u32; 3]], centre: Vector3<f64>, radius: f64) -> f64 {
    tris.iter()
        .map(|t| {
            let [a, b, c] = t.map(|i| ps[i as usize] - centre);
            let n = (b - a).cross(&(c - a)).normalize();
            radius - n.dot(&a).abs()
        })
        .fold(0.0, f64::max)
}

/// Depth along +Z where the ray through (u, v) first meets the sphere, and the cosine of the
/// incidence angle there.
fn sphere_hit(k: &Intrinsics, u: f64, v: f64, c: &Vector3<f64>, r: f64) -> Option<(f64, f64)> {
    let d = ray(k, u, v);
    let (a, b, cc) = (d.dot(&d), d.dot(c), c.dot(c) - r * r);
    let disc = b * b - a * cc;
    if disc < 0.0 {
        return None;
    }
    let t = (b - disc.sqrt()) / a;
    let hit = d * t;
    let cos = (c - hit).normalize().dot(&d.normalize());
    Some((t, cos))
}

#[test]
fn plane_depth_matches_the_ray_plane_intersection() {
    let view = full_view();
    let mut tile = DepthTile::new();
    for (name, rot) in [
        ("facing", Rotation3::identity()),
        (
            "tilted 30 deg about Y",
            Rotation3::from_axis_angle(&Vector3::y_axis(), PI / 6.0),
        ),
        (
            "tilted 30 deg about a diagonal",
            Rotation3::from_axis_angle(
                &nalgebra::Unit::new_normalize(Vector3::new(1.0, 1.0, 0.0)),
                PI / 6.0,
            ),
        ),
    ] {
        let corners = quad(Vector3::new(40.0, -25.0, 2000.0), 700.0, 500.0, rot);
        let n = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
        let positions = to_f32(&corners);
        let triangles = [[0, 1, 2], [0, 2, 3]];
        render::render_depth(&positions, &triangles, &view, &mut tile);
        let (mut covered, mut worst) = (0usize, 0f64);
        for y in 0..480 {
            for x in 0..640 {
                let d = tile.at(x, y) as f64;
                let (u, v) = (x as f64, y as f64);
                let m = polygon_margin(&K, u, v, &corners, 100.0);
                if m > 0.5 {
                    assert!(d > 0.0, "{name}: ({x},{y}) inside by {m:.2} px is empty");
                } else if m < -0.5 {
                    assert_eq!(d, 0.0, "{name}: ({x},{y}) outside by {m:.2} px is covered");
                }
                if d > 0.0 {
                    covered += 1;
                    let err = (d - plane_depth(&K, u, v, &corners[0], &n)).abs();
                    worst = worst.max(err);
                    assert!(err <= 0.5, "{name}: ({x},{y}) depth {d} off by {err} mm");
                }
            }
        }
        assert!(covered > 50_000, "{name}: only {covered} px covered");
        assert!(worst < 0.05, "{name}: worst depth error {worst} mm");
    }
}

#[test]
fn sphere_depth_silhouette_and_vertices_match_the_analytic_sphere() {
    let c = Vector3::new(0.0, 0.0, 2000.0);
    let r = 300.0;
    let (ps, tris) = icosphere(5, c, r);
    assert_eq!(tris.len(), 20_480);
    let sag = sagitta(&ps, &tris, c, r);
    // Edge ~11 mm: sagitta ~ e^2 / (6 r), well under the 0.5 mm budget.
    assert!(sag < 0.15, "sagitta {sag} mm");
    let positions = to_f32(&ps);
    let view = full_view();
    let mut tile = DepthTile::new();
    render::render_depth(&positions, &tris, &view, &mut tile);
    // On the optical axis the outline is a circle about the principal point.
    let outline_px = K.fx * (r / c.norm()).asin().tan();
    let sag_px = sag * K.fx / (c.norm() - r);
    let (mut inside_checked, mut worst) = (0, 0f64);
    for y in 0..480u32 {
        for x in 0..640u32 {
            let (u, v) = (x as f64, y as f64);
            let rho = ((u - K.cx).powi(2) + (v - K.cy).powi(2)).sqrt();
            let d = tile.at(x, y) as f64;
            if rho < outline_px - 0.5 - sag_px {
                assert!(d > 0.0, "({x},{y}) inside the outline is empty");
            } else if rho > outline_px + 0.5 {
                assert_eq!(d, 0.0, "({x},{y}) outside the outline is covered");
            }
            if rho < 0.8 * outline_px {
                let (t, cos) = sphere_hit(&K, u, v, &c, r).unwrap();
                // The inscribed polyhedron lies behind the sphere by at most the sagitta
                // (radially), i.e. sagitta / cos(incidence) along the ray.
                let tol = sag / cos * 1.1 + 0.01;
                assert!(tol < 0.5, "tolerance {tol} mm at ({x},{y})");
                let err = d - t;
                assert!(
                    (-0.01..=tol).contains(&err),
                    "({x},{y}) depth {d} vs sphere {t}: {err} mm (tol {tol})"
                );
                worst = worst.max(err.abs());
                inside_checked += 1;
            }
        }
    }
    assert!(inside_checked > 12_000, "{inside_checked}");
    assert!(worst < 0.3, "worst {worst}");
    // Every vertex well inside the outline projects onto a covered pixel.
    for p in &positions {
        let (u, v) = view.project(p).unwrap();
        let rho = ((u - K.cx).powi(2) + (v - K.cy).powi(2)).sqrt();
        if rho < outline_px - 1.5 {
            let (x, y) = (u.round() as u32, v.round() as u32);
            assert!(
                tile.at(x, y) > 0.0,
                "vertex {p} at ({u:.2},{v:.2}) not covered"
            );
        }
    }
}

#[test]
fn backface_culling_gives_the_same_image_on_closed_meshes() {
    let (ps, tris) = icosphere(4, Vector3::new(-120.0, 60.0, 1500.0), 400.0);
    let positions = to_f32(&ps);
    let view = full_view();
    let (mut both, mut front) = (DepthTile::new(), DepthTile::new());
    render::render_depth(&positions, &tris, &view, &mut both);
    render::render_depth(
        &positions,
        &tris,
        &view.with_backface_culling(true),
        &mut front,
    );
    assert_eq!(both.depth_mm(), front.depth_mm());
    // The body: rest pose and a posed one.
    let mut r = BatchRenderer::new(m1()).unwrap();
    let mut verts = Vec::new();
    for pose in [facing_pose(0.0), random_poses(1, 7)[0]] {
        r.posed_vertices(&pose, &mut verts);
        render::render_depth(&verts, r.triangles(), &view, &mut both);
        render::render_depth(
            &verts,
            r.triangles(),
            &view.with_backface_culling(true),
            &mut front,
        );
        let differ = both
            .depth_mm()
            .iter()
            .zip(front.depth_mm())
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(differ, 0, "{differ} pixels differ with culling");
        // Culling really drops faces: with the winding reversed it keeps the far side only.
        let back: Vec<[u32; 3]> = r.triangles().iter().map(|t| [t[0], t[2], t[1]]).collect();
        render::render_depth(&verts, &back, &view.with_backface_culling(true), &mut front);
        let (mut deeper, mut covered) = (0, 0);
        for (&a, &b) in both.depth_mm().iter().zip(front.depth_mm()) {
            if a > 0.0 {
                covered += 1;
                assert!(b == 0.0 || b >= a, "a back face in front of the surface");
                deeper += (b > a + 10.0) as usize;
            }
        }
        assert!(
            deeper * 10 > covered * 9,
            "{deeper} of {covered} show the far side"
        );
    }
}

/// A grid of `nx x ny` cells on a plane, cell diagonals alternating; `jitter` moves interior
/// vertices within a square of that fraction of a cell (seeded; 0.3 keeps every triangle
/// unfolded).
fn grid(
    corners: &[Vector3<f64>],
    nx: usize,
    ny: usize,
    jitter: f64,
    seed: u64,
) -> (Vec<Point3<f32>>, Vec<[u32; 3]>) {
    let mut rng = Lcg(seed);
    let mut ps = Vec::new();
    for j in 0..=ny {
        for i in 0..=nx {
            let (mut s, mut t) = (i as f64 / nx as f64, j as f64 / ny as f64);
            if i > 0 && i < nx && j > 0 && j < ny {
                s += (rng.next() - 0.5) * jitter / nx as f64;
                t += (rng.next() - 0.5) * jitter / ny as f64;
            }
            let top = corners[0] + (corners[1] - corners[0]) * s;
            let bottom = corners[3] + (corners[2] - corners[3]) * s;
            let p = top + (bottom - top) * t;
            ps.push(Point3::new(p.x as f32, p.y as f32, p.z as f32));
        }
    }
    let id = |i: usize, j: usize| (j * (nx + 1) + i) as u32;
    let mut tris = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let (a, b, c, d) = (id(i, j), id(i + 1, j), id(i + 1, j + 1), id(i, j + 1));
            if (i + j) % 2 == 0 {
                tris.push([a, b, c]);
                tris.push([a, c, d]);
            } else {
                tris.push([a, b, d]);
                tris.push([b, c, d]);
            }
        }
    }
    (ps, tris)
}

struct Lcg(u64);

impl Lcg {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        (self.0 >> 11) as f64 / (1u64 << 53) as f64
    }
}

#[test]
fn fine_meshes_cover_every_interior_pixel_exactly_once() {
    let view = full_view();
    let mut scratch = Scratch::new();
    let mut counts = Vec::new();
    // Corners that project exactly onto pixel centres: every grid line of the first case runs
    // through pixel centres, so the tie rule decides thousands of pixels.
    let z = 1500.0;
    let at = |u: f64, v: f64| Vector3::new((u - K.cx) * z / K.fx, (v - K.cy) * z / K.fy, z);
    let aligned = vec![
        at(100.0, 80.0),
        at(500.0, 80.0),
        at(500.0, 400.0),
        at(100.0, 400.0),
    ];
    let tilted: Vec<Vector3<f64>> = quad(
        Vector3::new(0.0, 0.0, 1800.0),
        600.0,
        450.0,
        Rotation3::from_euler_angles(0.4, -0.5, 0.3),
    );
    for (name, corners, nx, ny, jitter) in [
        ("pixel-aligned 2 px cells", &aligned, 200, 160, 0.0),
        ("pixel-aligned 1 px cells", &aligned, 400, 320, 0.0),
        ("jittered 3 px cells", &aligned, 133, 107, 0.3),
        ("tilted, jittered", &tilted, 150, 120, 0.3),
    ] {
        let (ps, tris) = grid(corners, nx, ny, jitter, 42);
        render::coverage(&ps, &tris, &view, &mut scratch, &mut counts);
        let (mut interior, mut max) = (0, 0);
        for y in 0..480 {
            for x in 0..640 {
                let c = counts[y * 640 + x];
                max = max.max(c);
                let m = polygon_margin(&K, x as f64, y as f64, corners, 100.0);
                if m > 0.5 {
                    assert_eq!(c, 1, "{name}: interior pixel ({x},{y}) covered {c} times");
                    interior += 1;
                } else if m < -0.5 {
                    assert_eq!(c, 0, "{name}: outside pixel ({x},{y}) covered");
                }
            }
        }
        assert!(max <= 1, "{name}: a pixel is covered {max} times");
        assert!(interior > 50_000, "{name}: {interior} interior pixels");
    }
    // The aligned quad's own border follows the top-left rule: its 400 x 320 pixel-centre
    // box [100, 500) x [80, 400) is covered exactly.
    let (ps, tris) = grid(&aligned, 1, 1, 0.0, 0);
    render::coverage(&ps, &tris, &view, &mut scratch, &mut counts);
    for y in 0..480 {
        for x in 0..640 {
            let want = ((100..500).contains(&x) && (80..400).contains(&y)) as u32;
            assert_eq!(counts[y * 640 + x], want, "({x},{y})");
        }
    }
}

#[test]
fn triangles_crossing_the_near_plane_render_their_visible_part() {
    let view = full_view();
    let mut tile = DepthTile::new();
    let mut scratch = Scratch::new();
    let mut counts = Vec::new();
    let cases: Vec<(&str, Vec<Vector3<f64>>)> = vec![
        (
            "one corner behind the camera",
            vec![
                Vector3::new(-300.0, -250.0, -600.0),
                Vector3::new(700.0, -150.0, 1500.0),
                Vector3::new(-250.0, 450.0, 1200.0),
            ],
        ),
        (
            "two corners behind the camera",
            vec![
                Vector3::new(-300.0, -250.0, -600.0),
                Vector3::new(500.0, 200.0, -50.0),
                Vector3::new(-100.0, 150.0, 900.0),
            ],
        ),
        (
            "a floor running under the camera",
            vec![
                Vector3::new(-3000.0, 800.0, -2000.0),
                Vector3::new(3000.0, 800.0, -2000.0),
                Vector3::new(0.0, 800.0, 8000.0),
            ],
        ),
        (
            "far beyond the guard band",
            vec![
                Vector3::new(-2.0e6, -100.0, 101.0),
                Vector3::new(2.0e6, -80.0, 150.0),
                Vector3::new(10.0, 3.0e5, 3000.0),
            ],
        ),
    ];
    for (name, corners) in &cases {
        let n = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
        let positions = to_f32(corners);
        let tris = [[0, 1, 2]];
        render::render_depth(&positions, &tris, &view, &mut tile);
        let mut covered = 0;
        for y in 0..480 {
            for x in 0..640 {
                let (u, v) = (x as f64, y as f64);
                let d = tile.at(x, y) as f64;
                let m = polygon_margin(&K, u, v, corners, 100.0);
                if m > 0.5 {
                    assert!(d > 0.0, "{name}: ({x},{y}) inside by {m:.2} px is empty");
                } else if m < -0.5 {
                    assert_eq!(d, 0.0, "{name}: ({x},{y}) outside by {m:.2} px is covered");
                }
                if d > 0.0 {
                    covered += 1;
                    assert!(
                        d >= 100.0 - 0.01,
                        "{name}: depth {d} in front of the near plane"
                    );
                    let want = plane_depth(&K, u, v, &corners[0], &n);
                    // Seen at a grazing angle depth changes fast across the image: allow what
                    // snapping corners to 1/4096 px can move it.
                    let slope = (plane_depth(&K, u + 0.01, v, &corners[0], &n) - want)
                        .abs()
                        .max((plane_depth(&K, u, v + 0.01, &corners[0], &n) - want).abs())
                        / 0.01;
                    let err = (d - want).abs();
                    let tol = 0.5 + slope / 1024.0 + 1e-6 * want;
                    assert!(err <= tol, "{name}: ({x},{y}) {d} vs {want}, tol {tol}");
                }
            }
        }
        assert!(covered > 1000, "{name}: {covered} px");
        // Split into a fan around an interior point: the pieces share clipped edges and still
        // cover each pixel once.
        let mid = (corners[0] + corners[1] + corners[2]) / 3.0;
        let mut fan = corners.clone();
        fan.push(mid);
        let fan_tris = [[0, 1, 3], [1, 2, 3], [2, 0, 3]];
        render::coverage(&to_f32(&fan), &fan_tris, &view, &mut scratch, &mut counts);
        let max = counts.iter().max().copied().unwrap_or(0);
        assert!(max <= 1, "{name}: clipped fan covers a pixel {max} times");
        let fan_covered = counts.iter().filter(|&&c| c == 1).count();
        assert!(
            fan_covered.abs_diff(covered) <= covered / 50 + 20,
            "{name}: {fan_covered} vs {covered}"
        );
    }
    // Entirely behind the camera: nothing.
    let behind = to_f32(&[
        Vector3::new(-300.0, -250.0, -600.0),
        Vector3::new(300.0, -250.0, -600.0),
        Vector3::new(0.0, 250.0, 50.0),
    ]);
    render::render_depth(&behind, &[[0, 1, 2]], &view, &mut tile);
    assert!(tile.depth_mm().iter().all(|&d| d == 0.0));
}

#[test]
fn the_far_plane_cuts_per_pixel() {
    let view = View::new(&K, Viewport::full(&K), 640, 480, 100.0, 3000.0).unwrap();
    let corners = quad(
        Vector3::new(0.0, 0.0, 3000.0),
        800.0,
        600.0,
        Rotation3::from_axis_angle(&Vector3::y_axis(), 0.8),
    );
    let mut tile = DepthTile::new();
    render::render_depth(&to_f32(&corners), &[[0, 1, 2], [0, 2, 3]], &view, &mut tile);
    let d = tile.depth_mm();
    assert!(
        d.iter().all(|&z| z <= 3000.0),
        "a pixel beyond the far plane"
    );
    assert!(d.iter().filter(|&&z| z > 0.0).count() > 10_000);
    assert!(d.iter().any(|&z| z > 2950.0));
    // One corner behind the camera, two beyond the far plane: the middle still shows.
    let long = [
        Point3::new(-50.0, -40.0, -500.0),
        Point3::new(-300.0, 200.0, 6000.0),
        Point3::new(300.0, 250.0, 6000.0),
    ];
    render::render_depth(&long, &[[0, 1, 2]], &view, &mut tile);
    let shown: Vec<f32> = tile
        .depth_mm()
        .iter()
        .copied()
        .filter(|&z| z > 0.0)
        .collect();
    assert!(shown.len() > 1000, "{} px", shown.len());
    assert!(shown.iter().all(|&z| (100.0..=3000.0).contains(&z)));
}

/// The zoomed tile samples the full image at the points `tile_to_image` names.
#[test]
fn zoomed_tiles_sample_the_full_image_at_matching_pixel_centres() {
    let c = Vector3::new(35.0, -20.0, 1900.0);
    let (ps, tris) = icosphere(5, c, 350.0);
    let positions = to_f32(&ps);
    let mut full = DepthTile::new();
    render::render_depth(&positions, &tris, &full_view(), &mut full);
    let outline_margin = |u: f64, v: f64| {
        let d = ray(&K, u, v).normalize();
        let ang = d.angle(&c.normalize());
        let edge = (350.0 / c.norm()).asin();
        (edge - ang) * K.fx
    };
    // Down by 3 (tile centres land on every third full-image centre), and up by 3 (every third
    // tile centre lands on a full-image centre).
    for (vp, tw, th, step, offset, name) in [
        (
            Viewport::new(90.0, 60.0, 450.0, 360.0),
            150,
            120,
            3.0,
            1.0,
            "down x3",
        ),
        (
            Viewport::new(200.0, 150.0, 60.0, 45.0),
            180,
            135,
            1.0 / 3.0,
            -1.0 / 3.0,
            "up x3",
        ),
    ] {
        let view = View::new(&K, vp, tw, th, 100.0, 10_000.0).unwrap();
        let mut tile = DepthTile::new();
        render::render_depth(&positions, &tris, &view, &mut tile);
        let (mut compared, mut worst, mut worst_inner) = (0, 0f32, 0f32);
        for j in 0..th {
            for i in 0..tw {
                let (u, v) = view.tile_to_image(i as f64, j as f64);
                // The formula, written out independently.
                assert!((u - (vp.x0 + offset + step * i as f64)).abs() < 1e-9);
                assert!((v - (vp.y0 + offset + step * j as f64)).abs() < 1e-9);
                if (u - u.round()).abs() > 1e-9 || (v - v.round()).abs() > 1e-9 {
                    continue;
                }
                let (zt, zf) = (tile.at(i, j), full.at(u.round() as u32, v.round() as u32));
                if zt > 0.0 && zf > 0.0 {
                    worst = worst.max((zt - zf).abs());
                    if outline_margin(u, v) > 2.0 {
                        worst_inner = worst_inner.max((zt - zf).abs());
                    }
                    compared += 1;
                } else if zt > 0.0 || zf > 0.0 {
                    let m = outline_margin(u, v);
                    assert!(
                        m.abs() < 0.5,
                        "{name}: ({i},{j}) coverage differs {m:.2} px inside"
                    );
                }
            }
        }
        assert!(compared > 500, "{name}: {compared}");
        assert!(worst < 1.0, "{name}: {worst} mm");
        assert!(
            worst_inner < 0.05,
            "{name}: {worst_inner} mm (exact sampling)"
        );
    }
}

/// The 4 x 4 pixels around the 2 x 2 block at (x, y) are all covered and their second
/// differences stay under 3 mm: no edge, crease or occlusion boundary near the block.
fn smooth(full: &DepthTile, x: u32, y: u32) -> bool {
    if x == 0 || y == 0 {
        return false;
    }
    let z = |dx: u32, dy: u32| full.at(x - 1 + dx, y - 1 + dy);
    for a in 0..4 {
        for b in 0..4 {
            if z(a, b) == 0.0 {
                return false;
            }
        }
    }
    for a in 0..4 {
        for b in 1..3 {
            let along_x = z(b - 1, a) - 2.0 * z(b, a) + z(b + 1, a);
            let along_y = z(a, b - 1) - 2.0 * z(a, b) + z(a, b + 1);
            if along_x.abs() > 3.0 || along_y.abs() > 3.0 {
                return false;
            }
        }
    }
    true
}

#[test]
fn a_half_size_zoomed_tile_matches_the_box_averaged_full_render() {
    let mut r = BatchRenderer::new(m1()).unwrap();
    let pose = random_poses(1, 3)[0];
    let view = full_view();
    let mut full = DepthTile::new();
    r.render_depth(&pose, &view, &mut full);
    // An even-sized box around the body; the tile halves it.
    let (mut lo, mut hi) = ((640u32, 480u32), (0u32, 0u32));
    for y in 0..480 {
        for x in 0..640 {
            if full.at(x, y) > 0.0 {
                lo = (lo.0.min(x), lo.1.min(y));
                hi = (hi.0.max(x), hi.1.max(y));
            }
        }
    }
    let (x0, y0) = (lo.0.saturating_sub(6) & !1, lo.1.saturating_sub(6) & !1);
    let (w, h) = ((hi.0 + 8 - x0) & !1, (hi.1 + 8 - y0) & !1);
    let vp = Viewport::new(x0 as f64, y0 as f64, w as f64, h as f64);
    let zoom = View::new(&K, vp, w / 2, h / 2, 100.0, 10_000.0).unwrap();
    let mut tile = DepthTile::new();
    r.render_depth(&pose, &zoom, &mut tile);
    let (mut compared, mut covered, mut worst, mut sum) = (0, 0, 0f32, 0f64);
    for j in 0..h / 2 {
        for i in 0..w / 2 {
            let zt = tile.at(i, j);
            let (u, v) = zoom.tile_to_image(i as f64, j as f64);
            assert_eq!(
                (u, v),
                ((x0 + 2 * i) as f64 + 0.5, (y0 + 2 * j) as f64 + 0.5)
            );
            let block = [(0, 0), (1, 0), (0, 1), (1, 1)]
                .map(|(dx, dy)| full.at(x0 + 2 * i + dx, y0 + 2 * j + dy));
            covered += (zt > 0.0) as usize;
            if zt > 0.0 && smooth(&full, x0 + 2 * i, y0 + 2 * j) {
                let avg = block.iter().sum::<f32>() / 4.0;
                worst = worst.max((zt - avg).abs());
                sum += (zt - avg).abs() as f64;
                compared += 1;
            }
        }
    }
    assert!(compared * 10 > covered * 6, "{compared} of {covered}");
    let mean = sum / compared as f64;
    eprintln!("box average: {compared} of {covered} compared, worst {worst}, mean {mean} mm");
    assert!(worst < 1.0, "worst {worst} mm");
    // Half a pixel off would show as slope x 0.5 px: millimetres on the turned torso.
    assert!(mean < 0.15, "mean {mean} mm");
}

#[test]
fn an_anisotropic_fractional_viewport_renders_the_right_rays() {
    let vp = Viewport::new(223.4, 167.9, 211.3, 150.7);
    let view = View::new(&K, vp, 100, 100, 100.0, 10_000.0).unwrap();
    let corners = quad(
        Vector3::new(-30.0, 10.0, 2000.0),
        250.0,
        180.0,
        Rotation3::from_euler_angles(0.3, 0.5, 0.1),
    );
    let n = (corners[1] - corners[0]).cross(&(corners[2] - corners[0]));
    let mut tile = DepthTile::new();
    render::render_depth(&to_f32(&corners), &[[0, 1, 2], [0, 2, 3]], &view, &mut tile);
    let (sx, sy) = (100.0 / vp.width, 100.0 / vp.height);
    let mut covered = 0;
    for j in 0..100 {
        for i in 0..100 {
            let u = vp.x0 + (i as f64 + 0.5) / sx - 0.5;
            let v = vp.y0 + (j as f64 + 0.5) / sy - 0.5;
            let d = tile.at(i, j) as f64;
            // Margin in tile pixels: image pixels times the smaller scale.
            let m = polygon_margin(&K, u, v, &corners, 100.0) * sx.min(sy);
            if m > 0.5 {
                assert!(d > 0.0, "({i},{j}) empty");
            } else if m < -0.5 {
                assert_eq!(d, 0.0, "({i},{j}) covered");
            }
            if d > 0.0 {
                covered += 1;
                let want = plane_depth(&K, u, v, &corners[0], &n);
                assert!((d - want).abs() < 0.5, "({i},{j}): {d} vs {want}");
            }
        }
    }
    assert!(covered > 3000, "{covered}");
    // Tile intrinsics as written in the docs.
    let t = view.tile_intrinsics();
    assert!((t.fx - K.fx * sx).abs() < 1e-9 && (t.fy - K.fy * sy).abs() < 1e-9);
    assert!((t.cx - ((K.cx + 0.5 - vp.x0) * sx - 0.5)).abs() < 1e-9);
    assert!((t.cy - ((K.cy + 0.5 - vp.y0) * sy - 0.5)).abs() < 1e-9);
    // The whole image at another size is `Intrinsics::scaled_to`.
    let scaled = View::new(&K, Viewport::full(&K), 160, 120, 100.0, 10_000.0).unwrap();
    assert_eq!(*scaled.tile_intrinsics(), K.scaled_to(160, 120));
    let (a, b) = view.image_to_tile(300.25, 170.5);
    let (u, v) = view.tile_to_image(a, b);
    assert!((u - 300.25).abs() < 1e-9 && (v - 170.5).abs() < 1e-9);
}

/// The rest pose facing the camera (avatar +Y up = camera -Y, facing -Z), pelvis at 2.5 m,
/// turned by `yaw` about the body's vertical axis.
fn facing_pose(yaw: f32) -> Pose {
    let q = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f32::consts::PI)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), yaw);
    Pose::rest(Vector3::new(0.0, 0.0, 2500.0), q)
}

/// Seeded poses within a third of each Table 5.1 range about zero, near the camera's axis.
fn random_poses(n: usize, seed: u64) -> Vec<Pose> {
    let mut rng = Lcg(seed);
    (0..n)
        .map(|_| {
            let mut p = facing_pose((rng.next() as f32 - 0.5) * 1.2);
            p.root_mm += Vector3::new(
                (rng.next() as f32 - 0.5) * 200.0,
                (rng.next() as f32 - 0.5) * 100.0,
                (rng.next() as f32 - 0.5) * 300.0,
            );
            for (a, &(lo, hi)) in p.angles.iter_mut().zip(&ANGLE_LIMITS) {
                let t = rng.next() as f32;
                *a = (lo + (hi - lo) * t) / 3.0;
                *a = a.clamp(lo, hi);
            }
            p
        })
        .collect()
}

#[test]
fn a_batch_equals_single_renders() {
    let model = m1();
    let rig = model.rig.as_ref().unwrap();
    let map = PoseMap::new(&rig.skeleton).unwrap();
    let poses = random_poses(16, 11);
    let calib = Calibration::new(K);
    let vp = Viewport::new(170.0, 20.0, 300.0, 440.0).with_aspect(64, 64);
    for (view, blend) in [
        (
            View::zoomed(&calib, vp, 64, 64).unwrap(),
            Blend::DualQuaternion,
        ),
        (
            View::zoomed(&calib, Viewport::full(&K), 160, 120).unwrap(),
            Blend::Linear,
        ),
    ] {
        let mut r = BatchRenderer::new(model).unwrap().with_blend(blend);
        let px = view.pixels();
        let mut out = vec![f32::NAN; poses.len() * px];
        let mut joints = vec![[Point3::origin(); 13]; poses.len()];
        r.render_depth_batch_with_joints(&poses, &view, &mut out, &mut joints);
        // Again in a pool of another size, reusing the scratch: same values.
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(3)
            .build()
            .unwrap();
        let mut again = vec![1.0; poses.len() * px];
        pool.install(|| r.render_depth_batch(&poses, &view, &mut again));
        assert_eq!(out, again, "{blend:?}: batch differs between pools");
        let (mut skinner, mut globals, mut verts) = (Skinner::new(), Vec::new(), Vec::new());
        let mut tile = DepthTile::new();
        for (k, pose) in poses.iter().enumerate() {
            map.globals_into(&rig.skeleton, pose, &mut globals);
            skinner.skin(rig, &model.mesh.positions, &globals, blend, &mut verts);
            render::render_depth(&verts, &model.mesh.triangles, &view, &mut tile);
            let batch = &out[k * px..(k + 1) * px];
            assert_eq!(batch, tile.depth_mm(), "{blend:?}: pose {k} differs");
            assert!(
                batch.iter().filter(|&&d| d > 0.0).count() > px / 20,
                "pose {k} nearly empty"
            );
            assert_eq!(joints[k], map.eval_positions(&globals));
            assert_eq!(r.posed_joints(pose), joints[k]);
        }
    }
}

#[test]
fn a_posed_body_at_2_5_m_renders_within_its_extent() {
    let mut r = BatchRenderer::new(m1()).unwrap();
    let view = full_view();
    let mut tile = DepthTile::new();
    let mut verts = Vec::new();
    for pose in [facing_pose(0.3), random_poses(1, 5)[0]] {
        r.render_depth(&pose, &view, &mut tile);
        r.posed_vertices(&pose, &mut verts);
        let (zmin, zmax) = verts
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), p| (a.min(p.z), b.max(p.z)));
        assert!(zmin > 2000.0 && zmax < 3000.0, "{zmin}..{zmax}");
        let covered: Vec<f32> = tile
            .depth_mm()
            .iter()
            .copied()
            .filter(|&d| d > 0.0)
            .collect();
        assert!(
            (8_000..60_000).contains(&covered.len()),
            "{} px of body",
            covered.len()
        );
        for &d in &covered {
            assert!(
                d >= zmin - 0.01 && d <= zmax + 0.01,
                "{d} outside {zmin}..{zmax}"
            );
        }
        // The pelvis (between the hips) projects onto the body.
        let j = r.posed_joints(&pose);
        let hips = Point3::from((j[7].coords + j[10].coords) / 2.0);
        let (u, v) = view.project(&hips).unwrap();
        assert!(tile.at(u.round() as u32, v.round() as u32) > 0.0);
        // The silhouette's height matches the body's.
        let rows = (0..480)
            .filter(|&y| (0..640).any(|x| tile.at(x, y) > 0.0))
            .count();
        assert!((330..480).contains(&rows), "{rows} rows");
    }
}

#[test]
fn colour_renders_shade_with_a_headlight_and_match_the_depth_render() {
    let c = Vector3::new(0.0, 0.0, 1500.0);
    let (ps, tris) = icosphere(4, c, 300.0);
    let positions = to_f32(&ps);
    let colors: Vec<[f32; 3]> = ps.iter().map(|_| [1.0, 0.5, 0.25]).collect();
    let normals: Vec<Vector3<f32>> = ps
        .iter()
        .map(|p| {
            let n = (p - c).normalize();
            Vector3::new(n.x as f32, n.y as f32, n.z as f32)
        })
        .collect();
    let view = full_view();
    let mut rgbd = RgbdTile::new();
    let mut depth = DepthTile::new();
    render::render_depth(&positions, &tris, &view, &mut depth);
    for normals in [Some(&normals[..]), None] {
        let material = Material {
            colors: Some(&colors),
            normals,
            light: Headlight {
                ambient: 0.2,
                diffuse: 0.8,
            },
            background: [0, 0, 40],
            ..Material::default()
        };
        render::render_rgbd(&positions, &tris, &material, &view, &mut rgbd);
        assert_eq!(rgbd.depth().depth_mm(), depth.depth_mm());
        let img = rgbd.color();
        assert_eq!(img.dimensions(), (640, 480));
        // Facing the camera: full colour. Background: the background colour.
        let centre = img.get_pixel(K.cx.round() as u32, K.cy.round() as u32).0;
        assert!(
            centre[0] >= 250 && (126..=129).contains(&centre[1]),
            "{centre:?}"
        );
        assert_eq!(img.get_pixel(5, 5).0, [0, 0, 40]);
        // Near the rim the surface turns away: darker, but never below ambient.
        let outline = K.fx * (300.0f64 / 1500.0).asin().tan();
        let rim = img
            .get_pixel((K.cx + 0.97 * outline).round() as u32, K.cy.round() as u32)
            .0;
        assert!(rim[0] < 200 && rim[0] >= 50, "{rim:?}");
        // Covered pixels are exactly those with depth.
        for (i, px) in img.pixels().enumerate() {
            if depth.depth_mm()[i] == 0.0 {
                assert_eq!(px.0, [0, 0, 40]);
            }
        }
    }
    // The body in colour: vertex colours show (the shirt is blue).
    let mut r = BatchRenderer::new(m1()).unwrap();
    let pose = facing_pose(0.0);
    r.render_rgbd(&pose, &view, Headlight::default(), &mut rgbd);
    let j = r.posed_joints(&pose);
    let chest = Point3::from((j[0].coords * 2.0 + j[7].coords + j[10].coords) / 4.0);
    let (u, v) = view.project(&chest).unwrap();
    let px = rgbd.color().get_pixel(u.round() as u32, v.round() as u32).0;
    assert!(px[2] > px[0] && px[2] > 100, "chest colour {px:?}");
}

#[test]
fn depth_converts_to_whole_millimetres() {
    let mut out = [7u16; 6];
    render::depth_mm_to_u16(&[0.0, 0.4, 1234.49, 1234.5, 70_000.0, -3.0], &mut out);
    assert_eq!(out, [0, 1, 1234, 1235, 65535, 0]);
    let (ps, tris) = icosphere(2, Vector3::new(0.0, 0.0, 1000.0), 200.0);
    let mut tile = DepthTile::new();
    render::render_depth(&to_f32(&ps), &tris, &full_view(), &mut tile);
    let mut mm = Vec::new();
    tile.to_u16_mm(&mut mm);
    let frame = tile.to_frame();
    assert_eq!((frame.width, frame.height), (640, 480));
    for ((&d, &m), &f) in tile.depth_mm().iter().zip(&mm).zip(&frame.mm) {
        assert_eq!(m, if d > 0.0 { d.round() as u16 } else { 0 });
        assert_eq!(f, d);
    }
}

#[test]
fn bad_input_is_skipped_or_refused() {
    let view = full_view();
    let mut tile = DepthTile::new();
    let ps = vec![
        Point3::new(-100.0, -100.0, 1000.0),
        Point3::new(100.0, -100.0, 1000.0),
        Point3::new(0.0, 100.0, 1000.0),
        Point3::new(f32::NAN, 0.0, 1000.0),
    ];
    render::render_depth(&ps, &[[0, 1, 7], [0, 1, 3], [3, 3, 3]], &view, &mut tile);
    assert!(tile.depth_mm().iter().all(|&d| d == 0.0));
    render::render_depth(&ps, &[[0, 1, 7], [0, 1, 2]], &view, &mut tile);
    assert!(tile.depth_mm().iter().any(|&d| (d - 1000.0).abs() < 1e-3));
    let err = |r: anyhow::Result<View>| format!("{:#}", r.unwrap_err());
    let full = Viewport::full(&K);
    assert!(err(View::new(&K, full, 0, 10, 100.0, 1000.0)).contains("tile 0 x 10"));
    assert!(err(View::new(&K, full, 10, 10, 100.0, 50.0)).contains("near < far"));
    assert!(err(View::new(&K, full, 10, 10, 0.0, 50.0)).contains("near < far"));
    let nan = Viewport::new(f64::NAN, 0.0, 10.0, 10.0);
    assert!(err(View::new(&K, nan, 10, 10, 100.0, 1000.0)).contains("not finite"));
    let empty = Viewport::new(0.0, 0.0, 0.0, 10.0);
    assert!(err(View::new(&K, empty, 10, 10, 100.0, 1000.0)).contains("empty"));
    let bad_k = Intrinsics { fx: -1.0, ..K };
    assert!(err(View::new(&bad_k, full, 10, 10, 100.0, 1000.0)).contains("focal"));
    let unrigged = Model::unrigged(m1().mesh.clone());
    let e = BatchRenderer::new(&unrigged).unwrap_err();
    assert!(format!("{e:#}").contains("no rig"));
}

#[test]
fn viewport_helpers_enclose_and_keep_pixels_square() {
    let vp = Viewport::enclosing((100.0, 50.0), (199.0, 249.0), 5.0);
    assert_eq!(vp, Viewport::new(95.0, 45.0, 110.0, 210.0));
    let sq = vp.with_aspect(64, 64);
    assert!((sq.width - sq.height).abs() < 1e-9 && (sq.height - 210.0).abs() < 1e-9);
    assert!((sq.x0 + sq.width / 2.0 - (vp.x0 + vp.width / 2.0)).abs() < 1e-9);
    let wide = vp.with_aspect(160, 120);
    assert!((wide.width / wide.height - 160.0 / 120.0).abs() < 1e-9);
}

#[test]
fn renders_allocate_nothing_once_warm() {
    let calib = Calibration::new(K);
    let view = View::zoomed(&calib, Viewport::new(150.0, 60.0, 340.0, 340.0), 64, 64).unwrap();
    let (ps, tris) = icosphere(3, Vector3::new(0.0, 0.0, 2000.0), 300.0);
    let positions = to_f32(&ps);
    let mut tile = DepthTile::new();
    render::render_depth(&positions, &tris, &view, &mut tile);
    let n = allocations_of(|| render::render_depth(&positions, &tris, &view, &mut tile));
    assert_eq!(n, 0, "render_depth allocated");
    let mut rgbd = RgbdTile::new();
    let material = Material::default();
    render::render_rgbd(&positions, &tris, &material, &view, &mut rgbd);
    let n = allocations_of(|| render::render_rgbd(&positions, &tris, &material, &view, &mut rgbd));
    assert_eq!(n, 0, "render_rgbd allocated");
    // The batch, on worker threads that count.
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(2)
        .start_handler(|_| TRACKED.with(|t| t.set(true)))
        .build()
        .unwrap();
    let mut r = BatchRenderer::new(m1()).unwrap();
    let poses = random_poses(32, 21);
    let mut out = vec![0.0; poses.len() * view.pixels()];
    pool.install(|| r.render_depth_batch(&poses, &view, &mut out));
    let before = ALLOCATIONS.load(Ordering::SeqCst);
    pool.install(|| r.render_depth_batch(&poses, &view, &mut out));
    let n = ALLOCATIONS.load(Ordering::SeqCst) - before;
    eprintln!("batch of {}: {n} allocations", poses.len());
    // Skinning and rasterizing allocate nothing; `PoseMap::globals_into` still collects the rest
    // skeleton twice per pose (2 small vectors), and rayon's queues may grow once in a while.
    assert!(
        n <= 2 * poses.len() + 4,
        "{n} allocations for {} poses",
        poses.len()
    );
}

#[test]
fn snapshot_frames_a_body_sized_box_centred_and_filling_the_height() {
    use avatar::render::snapshot::{Snapshot, snapshot};
    let mesh = avatar::mesh::Mesh::cuboid(
        Point3::new(100.0, 900.0, -50.0),
        Vector3::new(400.0, 1800.0, 250.0),
    );
    let frame = mesh.bounds().unwrap();
    let options = Snapshot::default();
    let img = snapshot(&mesh, &frame, &options).unwrap();
    assert_eq!(img.dimensions(), (options.width, options.height));
    let covered: Vec<(u32, u32)> = img
        .enumerate_pixels()
        .filter(|(_, _, p)| p.0 != options.background)
        .map(|(x, y, _)| (x, y))
        .collect();
    let (x0, x1) = covered
        .iter()
        .fold((u32::MAX, 0), |a, p| (a.0.min(p.0), a.1.max(p.0)));
    let (y0, y1) = covered
        .iter()
        .fold((u32::MAX, 0), |a, p| (a.0.min(p.1), a.1.max(p.1)));
    // Centred within 2 px both ways; 80-92% of the height (the margin is 8% of the nearest face).
    let cx = (x0 + x1) as f32 / 2.0 - (options.width - 1) as f32 / 2.0;
    let cy = (y0 + y1) as f32 / 2.0 - (options.height - 1) as f32 / 2.0;
    assert!(
        cx.abs() <= 2.0 && cy.abs() <= 2.0,
        "off centre by {cx}, {cy} px"
    );
    let h = (y1 - y0 + 1) as f32 / options.height as f32;
    assert!((0.80..=0.93).contains(&h), "box fills {h} of the height");
    // Seen from the front, a 400 x 1800 mm face is about 4.5 times taller than wide.
    let aspect = (y1 - y0 + 1) as f32 / (x1 - x0 + 1) as f32;
    assert!((4.0..=4.8).contains(&aspect), "aspect {aspect}");
}
