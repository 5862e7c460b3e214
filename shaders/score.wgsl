// Compares every hypothesis' tile of the atlas with the observed tile and sums what the depth
// term needs (the CPU's `compare_tile`): one workgroup per hypothesis, a tree reduction in
// workgroup memory, one small record out.

struct Params {
    tile_w: u32,
    tile_h: u32,
    columns: u32,
    count: u32,
    clamp_mm: f32,
    _pad0: f32,
    _pad1: f32,
    _pad2: f32,
}

// Per pixel: observed depth (mm, as f32 bits) and class (0 unknown, 1 subject, 2 background,
// 3 floor).
struct Sums {
    matched_mm: f32,
    matched: u32,
    rendered_only: u32,
    floor_mm: f32,
    observed_only: u32,
    rendered: u32,
    _pad0: u32,
    _pad1: u32,
}

@group(0) @binding(0) var atlas: texture_2d<u32>;
@group(0) @binding(1) var<storage, read> observed: array<vec2<u32>>;
@group(0) @binding(2) var<uniform> params: Params;
@group(0) @binding(3) var<storage, read_write> sums: array<Sums>;

const GROUP: u32 = 256u;
var<workgroup> acc_f: array<vec2<f32>, 256>;
var<workgroup> acc_u: array<vec4<u32>, 256>;

@compute @workgroup_size(256)
fn cs_main(@builtin(workgroup_id) group: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let h = group.x;
    let origin = vec2<u32>((h % params.columns) * params.tile_w, (h / params.columns) * params.tile_h);
    let pixels = params.tile_w * params.tile_h;
    var f = vec2<f32>(0.0);
    var u = vec4<u32>(0u);
    var rendered = 0u;
    for (var i = lid; i < pixels; i += GROUP) {
        let xy = vec2<u32>(i % params.tile_w, i / params.tile_w);
        let r = bitcast<f32>(textureLoad(atlas, origin + xy, 0).x);
        let o = observed[i];
        let d = bitcast<f32>(o.x);
        let seen = r > 0.0;
        if (seen) {
            rendered += 1u;
        }
        switch o.y {
            case 1u: {
                if (seen) {
                    u.x += 1u;
                    f.x += min(abs(r - d), params.clamp_mm);
                } else {
                    u.z += 1u;
                }
            }
            case 2u: {
                if (seen) {
                    u.y += 1u;
                }
            }
            case 3u: {
                if (seen) {
                    f.y += clamp(d - r, 0.0, params.clamp_mm);
                }
            }
            default: {}
        }
    }
    u.w = rendered;
    acc_f[lid] = f;
    acc_u[lid] = u;
    workgroupBarrier();
    for (var stride = GROUP / 2u; stride > 0u; stride = stride / 2u) {
        if (lid < stride) {
            acc_f[lid] += acc_f[lid + stride];
            acc_u[lid] += acc_u[lid + stride];
        }
        workgroupBarrier();
    }
    if (lid == 0u && h < params.count) {
        let a = acc_f[0];
        let b = acc_u[0];
        sums[h] = Sums(a.x, b.x, b.y, a.y, b.z, b.w, 0u, 0u);
    }
}
