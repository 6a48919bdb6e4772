// Geometry pass: per pixel centre, the label of the nearest surface (0 = nothing), its normal in the
// camera frame (OpenCV axes, turned to face the camera) and, through the depth buffer, its depth. Each
// instance carries clip_from_mesh (computed in f64 on the CPU), camera_from_mesh and its normal matrix
// (inverse transpose of the 3x3 part), and a label. Mesh files do not always wind their triangles
// consistently, so nothing is culled and the normal is flipped towards the camera instead.

struct VertexIn {
    @location(0) position: vec3<f32>,
    @location(1) normal: vec3<f32>,
    @location(2) c0: vec4<f32>,
    @location(3) c1: vec4<f32>,
    @location(4) c2: vec4<f32>,
    @location(5) c3: vec4<f32>,
    @location(6) m0: vec4<f32>,
    @location(7) m1: vec4<f32>,
    @location(8) m2: vec4<f32>,
    @location(9) m3: vec4<f32>,
    @location(10) n0: vec4<f32>,
    @location(11) n1: vec4<f32>,
    @location(12) n2: vec4<f32>,
    @location(13) label: vec4<u32>,
};

struct VertexOut {
    @builtin(position) clip: vec4<f32>,
    @location(0) p_in_camera: vec3<f32>,
    @location(1) n_in_camera: vec3<f32>,
    @location(2) @interpolate(flat) label: u32,
};

@vertex
fn vs_main(v: VertexIn) -> VertexOut {
    let clip_from_mesh = mat4x4<f32>(v.c0, v.c1, v.c2, v.c3);
    let camera_from_mesh = mat4x4<f32>(v.m0, v.m1, v.m2, v.m3);
    let normal_matrix = mat3x3<f32>(v.n0.xyz, v.n1.xyz, v.n2.xyz);
    var out: VertexOut;
    out.clip = clip_from_mesh * vec4<f32>(v.position, 1.0);
    out.p_in_camera = (camera_from_mesh * vec4<f32>(v.position, 1.0)).xyz;
    out.n_in_camera = normal_matrix * v.normal;
    out.label = v.label.x;
    return out;
}

@fragment
fn fs_main(in: VertexOut) -> @location(0) vec4<f32> {
    var n = normalize(in.n_in_camera);
    // the camera looks along +z from the origin: a normal facing it has dot(n, p) < 0
    if (dot(n, in.p_in_camera) > 0.0) {
        n = -n;
    }
    return vec4<f32>(n, f32(in.label));
}
