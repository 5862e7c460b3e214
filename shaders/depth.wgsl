// Renders one hypothesis of the skinned body into its tile of the atlas: linear-blend skinning
// with the hypothesis' bone matrices, the tile's pinhole projection (the CPU renderer's zoomed
// view), and camera-frame depth in mm written as the bits of an f32 into an R32Uint target.

struct Tile {
    // fx, fy, cx, cy of the tile (px; pixel centres at integer coordinates).
    intrinsics: vec4<f32>,
    // tile width, height (px), near, far (mm).
    size_range: vec4<f32>,
}

struct Bones {
    m: array<mat4x4<f32>, 21>,
}

@group(0) @binding(0) var<uniform> tile: Tile;
@group(1) @binding(0) var<uniform> bones: Bones;

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) joints: vec4<u32>,
    @location(2) weights: vec4<f32>,
}

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) depth_mm: f32,
}

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let rest = vec4<f32>(v.position, 1.0);
    var p = vec4<f32>(0.0);
    for (var k = 0u; k < 4u; k++) {
        let w = v.weights[k];
        if (w > 0.0) {
            p += w * (bones.m[v.joints[k]] * rest);
        }
    }
    let f = tile.intrinsics;
    let w_px = tile.size_range.x;
    let h_px = tile.size_range.y;
    let near = tile.size_range.z;
    let far = tile.size_range.w;
    // Tile pixel u = fx x / z + cx sits at framebuffer u + 0.5; NDC y points up.
    var out: VertexOut;
    out.clip = vec4<f32>(
        (2.0 * f.x / w_px) * p.x + (2.0 * (f.z + 0.5) / w_px - 1.0) * p.z,
        -(2.0 * f.y / h_px) * p.y - (2.0 * (f.w + 0.5) / h_px - 1.0) * p.z,
        (p.z - near) * far / (far - near),
        p.z,
    );
    out.depth_mm = p.z;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) u32 {
    return bitcast<u32>(in.depth_mm);
}
