// Unlit skeleton shader (ROPA skeleton pose images). Each instance carries its clip_from_mesh matrix
// (computed in f64 on the CPU: clip_from_camera * camera_from_world * world_from_shape * scale), a
// colour and a texture flag. Textured spheres use GENIMA's planar mapping: uv from the unit sphere's
// local x, y (the joint frame's x, y), so the vertical stripes turn with rotation about the joint z axis.
// Alpha is written as 1 so that the resolved alpha of the MSAA target is the pixel coverage.

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) m0: vec4<f32>,
    @location(3) m1: vec4<f32>,
    @location(4) m2: vec4<f32>,
    @location(5) m3: vec4<f32>,
    @location(6) colour: vec4<f32>,
    @location(7) params: vec4<f32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) uv: vec2<f32>,
    @location(1) colour: vec3<f32>,
    @location(2) @interpolate(flat) textured: f32,
};

@group(0) @binding(0) var stripes: texture_2d<f32>;
@group(0) @binding(1) var stripes_sampler: sampler;

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let clip_from_mesh = mat4x4<f32>(v.m0, v.m1, v.m2, v.m3);
    var out: VertexOut;
    out.clip = clip_from_mesh * vec4<f32>(v.position, 1.0);
    // unit sphere: x, y in [-1, 1] -> u, v in [0, 1]; texture v runs downwards
    out.uv = vec2<f32>(0.5 + 0.5 * v.position.x, 0.5 - 0.5 * v.position.y);
    out.colour = v.colour.rgb;
    out.textured = v.params.x;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    // sampled unconditionally (uniform control flow), then selected
    let stripe = textureSample(stripes, stripes_sampler, in.uv).r;
    let factor = select(1.0, stripe, in.textured > 0.5);
    return vec4<f32>(in.colour * factor, 1.0);
}
